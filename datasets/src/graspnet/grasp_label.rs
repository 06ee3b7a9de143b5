//! Grasp labels and their decoding into graspnetAPI's 17-float grasps (`REFERENCE.md` §2).
//!
//! - `grasp_label/NNN_labels.npz`: `points` (Np,3) in the model frame, `offsets`
//!   (Np,300,12,4,3) = (angle rad, depth m, width m), `collision` (Np,300,12,4) bool (the
//!   gripper against the object itself), `scores` (Np,300,12,4) = the smallest friction
//!   coefficient mu that holds, -1 when none does.
//! - `collision_label/scene_XXXX/collision_labels.npz`: `arr_i` (Np_i,300,12,4) bool, the
//!   gripper against the rest of the scene, i = line of `object_id_list.txt`.
//!
//! Offsets arrays are 172 KB per point, hundreds of MB per real object, so every reader here
//! streams point by point: memory is one point's block per open array.

use std::fs::File;
use std::io::{self, BufReader};
use std::path::Path;

use npyz::WriterBuilder;

use crate::DatasetError;

pub const NUM_VIEWS: usize = 300;
pub const NUM_ANGLES: usize = 12;
pub const NUM_DEPTHS: usize = 4;
/// Grasps per point: views x angles x depths.
pub const GRID: usize = NUM_VIEWS * NUM_ANGLES * NUM_DEPTHS;
/// graspnetAPI's `GRASP_HEIGHT`, metres.
pub const GRASP_HEIGHT: f32 = 0.02;
/// The four grasp depths of the grid, metres.
pub const DEPTHS: [f32; NUM_DEPTHS] = [0.01, 0.02, 0.03, 0.04];

/// In-plane angle `k` of the grid, radians (k pi / 12).
pub fn grid_angle(k: usize) -> f32 {
    k as f32 * std::f32::consts::PI / NUM_ANGLES as f32
}

/// The `n` views on a Fibonacci sphere, exactly graspnetAPI's `generate_views` (float32).
pub fn fibonacci_views(n: usize) -> Vec<[f32; 3]> {
    let phi = (5.0f64.sqrt() - 1.0) / 2.0;
    (0..n)
        .map(|i| {
            let i = i as f64;
            let z = (2.0 * i + 1.0) / n as f64 - 1.0;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let a = 2.0 * std::f64::consts::PI * i * phi;
            [(r * a.cos()) as f32, (r * a.sin()) as f32, z as f32]
        })
        .collect()
}

/// graspnetAPI's `batch_viewpoint_params_to_matrix` for one grasp: columns (approach,
/// closing, height) = [ax, ay, az] Rx(angle), with ax = towards (normalised),
/// ay = (-ax.y, ax.x, 0) normalised ((0,1,0) if zero), az = ax x ay. Row-major.
pub fn viewpoint_to_matrix(towards: [f32; 3], angle: f32) -> [f32; 9] {
    let n = (towards[0] * towards[0] + towards[1] * towards[1] + towards[2] * towards[2]).sqrt();
    let ax = towards.map(|v| v / n);
    let mut ay = [-towards[1], towards[0], 0.0];
    let ny = (ay[0] * ay[0] + ay[1] * ay[1]).sqrt();
    if ny == 0.0 {
        ay = [0.0, 1.0, 0.0];
    } else {
        ay = ay.map(|v| v / ny);
    }
    let az = [
        ax[1] * ay[2] - ax[2] * ay[1],
        ax[2] * ay[0] - ax[0] * ay[2],
        ax[0] * ay[1] - ax[1] * ay[0],
    ];
    let (s, c) = angle.sin_cos();
    // R2 = [ax ay az] as columns; R1 = [[1,0,0],[0,c,-s],[0,s,c]]; R = R2 R1.
    let mut r = [0.0f32; 9];
    for row in 0..3 {
        r[row * 3] = ax[row];
        r[row * 3 + 1] = ay[row] * c + az[row] * s;
        r[row * 3 + 2] = -ay[row] * s + az[row] * c;
    }
    r
}

/// One grasp in graspnetAPI's 17-float layout.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grasp(pub [f32; 17]);

impl Grasp {
    pub fn score(&self) -> f32 {
        self.0[0]
    }
    pub fn width(&self) -> f32 {
        self.0[1]
    }
    pub fn height(&self) -> f32 {
        self.0[2]
    }
    pub fn depth(&self) -> f32 {
        self.0[3]
    }
    /// Row-major rotation (columns: approach, closing, height).
    pub fn rotation(&self) -> [f32; 9] {
        self.0[4..13].try_into().expect("9")
    }
    pub fn translation(&self) -> [f32; 3] {
        self.0[13..16].try_into().expect("3")
    }
    pub fn object_id(&self) -> u32 {
        self.0[16] as u32
    }
    /// This grasp moved by a rigid `pose` (4x4 row-major): rotation and translation of the
    /// grasp frame, the same arithmetic as decoding with that pose.
    pub fn transformed(&self, pose: &[f64; 16]) -> Grasp {
        let pr: [f32; 9] = [0, 1, 2, 4, 5, 6, 8, 9, 10].map(|i| pose[i] as f32);
        let pt = [pose[3] as f32, pose[7] as f32, pose[11] as f32];
        let p = self.translation();
        let t = [0, 1, 2]
            .map(|r| pr[r * 3] * p[0] + pr[r * 3 + 1] * p[1] + pr[r * 3 + 2] * p[2] + pt[r]);
        let r = mat3_mul(&pr, &self.rotation());
        let mut g = self.0;
        g[4..13].copy_from_slice(&r);
        g[13..16].copy_from_slice(&t);
        Grasp(g)
    }

    /// The two fingertips, t + R [depth, +-(width/2 + 0.002), 0], in the grasp's frame of
    /// reference (the camera frame for decoded scene grasps).
    pub fn fingertips(&self) -> [[f32; 3]; 2] {
        let r = self.rotation();
        let t = self.translation();
        let d = self.depth();
        let half = self.width() / 2.0 + 0.002;
        [1.0f32, -1.0].map(|s| {
            let local = [d, s * half, 0.0];
            [0, 1, 2].map(|row| {
                t[row]
                    + r[row * 3] * local[0]
                    + r[row * 3 + 1] * local[1]
                    + r[row * 3 + 2] * local[2]
            })
        })
    }
}

/// The label arrays of one point, borrowed from the streaming reader.
pub struct PointLabels<'a> {
    pub index: usize,
    /// Model frame, metres.
    pub point: [f32; 3],
    /// GRID x (angle, depth, width).
    pub offsets: &'a [f32],
    /// GRID friction coefficients (-1 or 0: no grasp).
    pub scores: &'a [f32],
    /// GRID self-collision flags, when the file has `collision`.
    pub collision: Option<&'a [bool]>,
    /// GRID scene-collision flags, when a scene collision label was given.
    pub scene_collision: Option<&'a [bool]>,
}

type Npz = npyz::npz::NpzArchive<BufReader<File>>;

fn open_npz(path: &Path) -> Result<Npz, DatasetError> {
    if !path.is_file() {
        return Err(DatasetError::invalid(
            path,
            "missing file (expected an .npz archive)",
        ));
    }
    npyz::npz::NpzArchive::open(path)
        .map_err(|e| DatasetError::invalid(path, format!("not a readable .npz archive: {e}")))
}

fn array<'a>(
    npz: &'a mut Npz,
    path: &Path,
    name: &str,
) -> Result<npyz::NpyFile<zip::read::ZipFile<'a>>, DatasetError> {
    match npz.by_name(name) {
        Ok(Some(a)) => Ok(a),
        Ok(None) => Err(DatasetError::invalid(
            path,
            format!("has no array `{name}`"),
        )),
        Err(e) => Err(DatasetError::invalid(
            path,
            format!("array `{name}` is not readable .npy: {e}"),
        )),
    }
}

fn check_shape(
    path: &Path,
    name: &str,
    shape: &[u64],
    tail: &[u64],
    np: Option<u64>,
) -> Result<u64, DatasetError> {
    let ok =
        shape.len() == tail.len() + 1 && shape[1..] == *tail && np.is_none_or(|n| n == shape[0]);
    if !ok {
        let want = match np {
            Some(n) => format!(
                "[{n}, {}]",
                tail.iter()
                    .map(|v| v.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            None => format!(
                "[Np, {}]",
                tail.iter()
                    .map(|v| v.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        return Err(DatasetError::invalid(
            path,
            format!("array `{name}` has shape {shape:?}, expected {want}"),
        ));
    }
    Ok(shape[0])
}

/// IEEE half to single precision (exact).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match (exp, mant) {
        (0, 0) => sign,
        (0, _) => {
            // Subnormal: shift the mantissa up until its leading one is the implicit bit.
            let (mut e, mut m) = (127 - 15 + 1, mant);
            while m & 0x400 == 0 {
                m <<= 1;
                e -= 1;
            }
            sign | (e << 23) | ((m & 0x3ff) << 13)
        }
        (31, _) => sign | 0x7f80_0000 | (mant << 13),
        _ => sign | ((exp + 127 - 15) << 23) | (mant << 13),
    };
    f32::from_bits(bits)
}

/// A float array streamed as f32 whatever its float width.
fn float_stream<'a, R: io::Read + 'a>(
    npy: npyz::NpyFile<R>,
    path: &Path,
    name: &str,
) -> Result<Box<dyn Iterator<Item = io::Result<f32>> + 'a>, DatasetError> {
    let descr = npy.dtype().descr();
    if npy.order() != npyz::Order::C {
        return Err(DatasetError::invalid(
            path,
            format!("array `{name}` is not C-ordered"),
        ));
    }
    let bad = |e: npyz::DTypeError| DatasetError::invalid(path, format!("array `{name}`: {e}"));
    Ok(match descr.as_str() {
        "'<f4'" => Box::new(npy.data::<f32>().map_err(bad)?),
        "'<f8'" => Box::new(npy.data::<f64>().map_err(bad)?.map(|r| r.map(|v| v as f32))),
        // Half floats are read raw (npyz's `half` feature is off): 2 bytes a value after the header.
        "'<f2'" => {
            let mut r = npy.into_inner();
            Box::new(std::iter::from_fn(move || {
                let mut b = [0u8; 2];
                match r.read_exact(&mut b) {
                    Ok(()) => Some(Ok(f16_to_f32(u16::from_le_bytes(b)))),
                    Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => None,
                    Err(e) => Some(Err(e)),
                }
            }))
        }
        other => {
            return Err(DatasetError::invalid(
                path,
                format!("array `{name}` has dtype {other}, expected float16, float32 or float64"),
            ));
        }
    })
}

fn bool_stream<'a, R: io::Read + 'a>(
    npy: npyz::NpyFile<R>,
    path: &Path,
    name: &str,
) -> Result<Box<dyn Iterator<Item = io::Result<bool>> + 'a>, DatasetError> {
    let descr = npy.dtype().descr();
    let bad = |e: npyz::DTypeError| DatasetError::invalid(path, format!("array `{name}`: {e}"));
    Ok(match descr.as_str() {
        "'|b1'" => Box::new(npy.data::<bool>().map_err(bad)?),
        "'|u1'" => Box::new(npy.data::<u8>().map_err(bad)?.map(|r| r.map(|v| v != 0))),
        other => {
            return Err(DatasetError::invalid(
                path,
                format!("array `{name}` has dtype {other}, expected bool"),
            ));
        }
    })
}

fn fill<T>(
    it: &mut dyn Iterator<Item = io::Result<T>>,
    buf: &mut [T],
    path: &Path,
    name: &str,
) -> Result<(), DatasetError> {
    for slot in buf.iter_mut() {
        match it.next() {
            Some(Ok(v)) => *slot = v,
            Some(Err(e)) => {
                return Err(DatasetError::invalid(
                    path,
                    format!("array `{name}` is truncated or corrupt: {e}"),
                ));
            }
            None => {
                return Err(DatasetError::invalid(
                    path,
                    format!("array `{name}` ends early"),
                ));
            }
        }
    }
    Ok(())
}

/// Reads only the `points` array of a grasp label file, (Np,3) model frame.
pub fn read_label_points(path: &Path) -> Result<Vec<[f32; 3]>, DatasetError> {
    let mut npz = open_npz(path)?;
    let a = array(&mut npz, path, "points")?;
    let np = check_shape(path, "points", a.shape(), &[3], None)?;
    let it = float_stream(a, path, "points")?;
    // Grown as values arrive, so a header that claims more than the file holds costs nothing.
    let flat: Vec<f32> = it
        .take(np as usize * 3)
        .collect::<io::Result<_>>()
        .map_err(|e| {
            DatasetError::invalid(path, format!("array `points` is truncated or corrupt: {e}"))
        })?;
    if flat.len() as u64 != np * 3 {
        return Err(DatasetError::invalid(
            path,
            format!(
                "array `points` ends after {} of {} values",
                flat.len(),
                np * 3
            ),
        ));
    }
    Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// Streams a grasp label file point by point, together with the matching scene collision
/// array `arr_{index}` of `collision_label/scene_XXXX/collision_labels.npz` when given.
pub fn for_each_label_point(
    label_path: &Path,
    scene_collision: Option<(&Path, usize)>,
    mut visit: impl FnMut(&PointLabels<'_>) -> Result<(), DatasetError>,
) -> Result<(), DatasetError> {
    let points = read_label_points(label_path)?;
    let np = points.len() as u64;
    let grid = [NUM_VIEWS as u64, NUM_ANGLES as u64, NUM_DEPTHS as u64];
    let mut npz_off = open_npz(label_path)?;
    let mut npz_sc = open_npz(label_path)?;
    let mut npz_col = open_npz(label_path)?;
    let off = array(&mut npz_off, label_path, "offsets")?;
    check_shape(
        label_path,
        "offsets",
        off.shape(),
        &[grid[0], grid[1], grid[2], 3],
        Some(np),
    )?;
    let mut off = float_stream(off, label_path, "offsets")?;
    let sc = array(&mut npz_sc, label_path, "scores")?;
    check_shape(label_path, "scores", sc.shape(), &grid, Some(np))?;
    let mut sc = float_stream(sc, label_path, "scores")?;
    let has_collision = npz_col.array_names().any(|n| n == "collision");
    let mut col = if has_collision {
        let c = array(&mut npz_col, label_path, "collision")?;
        check_shape(label_path, "collision", c.shape(), &grid, Some(np))?;
        Some(bool_stream(c, label_path, "collision")?)
    } else {
        None
    };
    let mut scene_npz = match scene_collision {
        Some((p, _)) => Some(open_npz(p)?),
        None => None,
    };
    let mut scene = match (scene_npz.as_mut(), scene_collision) {
        (Some(npz), Some((p, i))) => {
            let name = format!("arr_{i}");
            let a = array(npz, p, &name)?;
            check_shape(p, &name, a.shape(), &grid, Some(np)).map_err(|e| {
                DatasetError::invalid(
                    p,
                    format!(
                        "{e} (the object's grasp label {} has {np} points)",
                        label_path.display()
                    ),
                )
            })?;
            Some((bool_stream(a, p, &name)?, p, name))
        }
        _ => None,
    };
    let mut offsets = vec![0.0f32; GRID * 3];
    let mut scores = vec![0.0f32; GRID];
    let mut collision = vec![false; GRID];
    let mut scene_col = vec![false; GRID];
    for (index, &point) in points.iter().enumerate() {
        fill(&mut *off, &mut offsets, label_path, "offsets")?;
        fill(&mut *sc, &mut scores, label_path, "scores")?;
        if let Some(c) = col.as_mut() {
            fill(&mut **c, &mut collision, label_path, "collision")?;
        }
        if let Some((s, p, name)) = scene.as_mut() {
            fill(&mut **s, &mut scene_col, p, name)?;
        }
        visit(&PointLabels {
            index,
            point,
            offsets: &offsets,
            scores: &scores,
            collision: col.as_ref().map(|_| &collision[..]),
            scene_collision: scene.as_ref().map(|_| &scene_col[..]),
        })?;
    }
    Ok(())
}

/// Decodes one object's grasps as graspnetAPI's `loadGrasp` (6-DOF) does: keep grid cells
/// with 0 < mu <= `fric_coef_thresh` and no scene collision; score 1.1 - mu; rotation and
/// translation by `pose` (4x4 row-major, model frame to camera frame).
pub fn decode_object_grasps(
    label_path: &Path,
    scene_collision: Option<(&Path, usize)>,
    pose: &[f64; 16],
    obj_id: u32,
    fric_coef_thresh: f32,
    mut emit: impl FnMut(Grasp),
) -> Result<(), DatasetError> {
    let views = fibonacci_views(NUM_VIEWS);
    // Per (view, angle): the model-frame rotation, then rotated by the pose.
    let pr: [f32; 9] = [0, 1, 2, 4, 5, 6, 8, 9, 10].map(|i| pose[i] as f32);
    let pt = [pose[3] as f32, pose[7] as f32, pose[11] as f32];
    let mut rotations: Vec<Option<[f32; 9]>> = vec![None; NUM_VIEWS * NUM_ANGLES];
    for_each_label_point(label_path, scene_collision, |pl| {
        let p = pl.point;
        let t = [0, 1, 2]
            .map(|r| pr[r * 3] * p[0] + pr[r * 3 + 1] * p[1] + pr[r * 3 + 2] * p[2] + pt[r]);
        for cell in 0..GRID {
            let mu = pl.scores[cell];
            if !(mu > 0.0 && mu <= fric_coef_thresh) {
                continue;
            }
            if pl.scene_collision.is_some_and(|c| c[cell]) {
                continue;
            }
            let va = cell / NUM_DEPTHS;
            let (angle, depth, width) = (
                pl.offsets[cell * 3],
                pl.offsets[cell * 3 + 1],
                pl.offsets[cell * 3 + 2],
            );
            let r = *rotations[va].get_or_insert_with(|| {
                let v = views[va / NUM_ANGLES];
                let local = viewpoint_to_matrix([-v[0], -v[1], -v[2]], angle);
                mat3_mul(&pr, &local)
            });
            let mut g = [0.0f32; 17];
            g[0] = 1.1 - mu;
            g[1] = width;
            g[2] = GRASP_HEIGHT;
            g[3] = depth;
            g[4..13].copy_from_slice(&r);
            g[13..16].copy_from_slice(&t);
            g[16] = obj_id as f32;
            emit(Grasp(g));
        }
        Ok(())
    })
}

fn mat3_mul(a: &[f32; 9], b: &[f32; 9]) -> [f32; 9] {
    let mut o = [0.0f32; 9];
    for r in 0..3 {
        for c in 0..3 {
            o[r * 3 + c] = (0..3).map(|k| a[r * 3 + k] * b[k * 3 + c]).sum();
        }
    }
    o
}

/// The label arrays of one object, as the generator produces them (in memory: generated
/// objects have few points).
#[derive(Clone, Debug, Default)]
pub struct GraspLabels {
    pub points: Vec<[f32; 3]>,
    /// Np x GRID x (angle, depth, width).
    pub offsets: Vec<f32>,
    /// Np x GRID.
    pub collision: Vec<bool>,
    /// Np x GRID; -1 where no mu of the ladder holds.
    pub scores: Vec<f32>,
}

fn zip_options() -> zip::write::FileOptions {
    zip::write::FileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .large_file(true)
}

/// Writes `data` as the compressed member `NAME.npy` of `npz`. npyz writes one element at a
/// time; the buffer hands zip's deflater large writes instead (each small write cleared its
/// 32 KB output buffer again: 83 % of the time of a scene's collision labels went there).
fn write_member<T: npyz::AutoSerialize>(
    npz: &mut npyz::npz::NpzWriter<io::BufWriter<std::fs::File>>,
    name: &str,
    shape: &[u64],
    data: impl IntoIterator<Item = T>,
) -> io::Result<()> {
    use std::io::Write;
    npz.zip_writer()
        .start_file(npyz::npz::file_name_from_array_name(name), zip_options())
        .map_err(io::Error::other)?;
    let mut buffer = io::BufWriter::with_capacity(1 << 16, npz.zip_writer());
    let mut w = npyz::WriteOptions::<T>::new()
        .default_dtype()
        .shape(shape)
        .writer(&mut buffer)
        .begin_nd()?;
    w.extend(data)?;
    w.finish()?;
    buffer.flush()
}

/// Writes `grasp_label/NNN_labels.npz` (compressed, like `np.savez_compressed`).
pub fn write_grasp_labels(path: &Path, labels: &GraspLabels) -> Result<(), DatasetError> {
    let np = labels.points.len();
    if labels.offsets.len() != np * GRID * 3
        || labels.scores.len() != np * GRID
        || labels.collision.len() != np * GRID
    {
        return Err(DatasetError::invalid(
            path,
            format!("label arrays do not match {np} points"),
        ));
    }
    let io = |e: io::Error| DatasetError::io(path, e);
    let mut npz = npyz::npz::NpzWriter::create(path).map_err(io)?;
    let grid = [NUM_VIEWS as u64, NUM_ANGLES as u64, NUM_DEPTHS as u64];
    let np = np as u64;
    let points = labels.points.iter().flatten().copied();
    write_member(&mut npz, "points", &[np, 3], points).map_err(io)?;
    let cells = [np, grid[0], grid[1], grid[2]];
    let offsets = labels.offsets.iter().copied();
    write_member(
        &mut npz,
        "offsets",
        &[np, grid[0], grid[1], grid[2], 3],
        offsets,
    )
    .map_err(io)?;
    write_member(
        &mut npz,
        "collision",
        &cells,
        labels.collision.iter().copied(),
    )
    .map_err(io)?;
    write_member(&mut npz, "scores", &cells, labels.scores.iter().copied()).map_err(io)?;
    npz.zip_writer()
        .finish()
        .map_err(|e| DatasetError::invalid(path, format!("cannot finish zip: {e}")))?;
    Ok(())
}

/// Writes `collision_label/scene_XXXX/collision_labels.npz`: `arr_i` = `per_object[i]`, each
/// Np_i x GRID.
pub fn write_collision_labels(path: &Path, per_object: &[Vec<bool>]) -> Result<(), DatasetError> {
    let io = |e: io::Error| DatasetError::io(path, e);
    let mut npz = npyz::npz::NpzWriter::create(path).map_err(io)?;
    for (i, c) in per_object.iter().enumerate() {
        if c.len() % GRID != 0 {
            return Err(DatasetError::invalid(
                path,
                format!("object {i}: {} flags is not a multiple of {GRID}", c.len()),
            ));
        }
        let np = (c.len() / GRID) as u64;
        let shape = [np, NUM_VIEWS as u64, NUM_ANGLES as u64, NUM_DEPTHS as u64];
        write_member(&mut npz, &format!("arr_{i}"), &shape, c.iter().copied()).map_err(io)?;
    }
    npz.zip_writer()
        .finish()
        .map_err(|e| DatasetError::invalid(path, format!("cannot finish zip: {e}")))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_floats() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x2e66), 0.099975586);
        assert_eq!(f16_to_f32(0x0001), 2.0f32.powi(-24));
        assert!(f16_to_f32(0x7c00).is_infinite());
        // A '<f2' .npy streams through the float reader.
        let mut header = String::from("{'descr': '<f2', 'fortran_order': False, 'shape': (3,), }");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        for h in [0x3c00u16, 0x2e66, 0xc000] {
            bytes.extend_from_slice(&h.to_le_bytes());
        }
        let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
        let v: Vec<f32> = float_stream(npy, Path::new("x.npy"), "x")
            .unwrap()
            .collect::<io::Result<_>>()
            .unwrap();
        assert_eq!(v, vec![1.0, 0.099975586, -2.0]);
    }

    #[test]
    fn views_and_rotation() {
        let v = fibonacci_views(300);
        assert_eq!(v.len(), 300);
        for p in &v {
            assert!(((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 1.0).abs() < 1e-5);
        }
        assert!((v[0][2] - (1.0 / 300.0 - 1.0)).abs() < 1e-6);
        let r = viewpoint_to_matrix([0.0, 0.0, -1.0], 0.3);
        // Orthonormal, first column the approach.
        assert!((r[6] + 1.0).abs() < 1e-6 && r[0].abs() < 1e-6 && r[3].abs() < 1e-6);
        for a in 0..3 {
            for b in 0..3 {
                let d: f32 = (0..3).map(|k| r[k * 3 + a] * r[k * 3 + b]).sum();
                assert!((d - if a == b { 1.0 } else { 0.0 }).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn write_stream_decode_and_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("000_labels.npz");
        let np = 2;
        let mut labels = GraspLabels {
            points: vec![[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]],
            offsets: vec![0.0; np * GRID * 3],
            collision: vec![false; np * GRID],
            scores: vec![-1.0; np * GRID],
        };
        // Point 1, view 5, angle 3, depth 2: mu 0.1.
        let cell = ((5 * NUM_ANGLES) + 3) * NUM_DEPTHS + 2;
        labels.scores[GRID + cell] = 0.1;
        labels.offsets[(GRID + cell) * 3..(GRID + cell) * 3 + 3].copy_from_slice(&[
            grid_angle(3),
            DEPTHS[2],
            0.05,
        ]);
        labels.scores[cell] = 0.5;
        write_grasp_labels(&path, &labels).unwrap();
        let pose = [
            1.0, 0.0, 0.0, 0.1, 0.0, 1.0, 0.0, 0.2, 0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 1.0,
        ];
        let mut got = Vec::new();
        decode_object_grasps(&path, None, &pose, 7, 0.2, |g| got.push(g)).unwrap();
        assert_eq!(got.len(), 1);
        let g = got[0];
        assert!(
            (g.score() - 1.0).abs() < 1e-6 && g.object_id() == 7 && (g.depth() - 0.03).abs() < 1e-7
        );
        assert_eq!(g.translation(), [0.11, 0.2, 0.5]);
        let v = fibonacci_views(NUM_VIEWS)[5];
        assert_eq!(
            g.rotation(),
            viewpoint_to_matrix([-v[0], -v[1], -v[2]], grid_angle(3))
        );
        // With a scene collision label flagging that cell, nothing survives.
        let cpath = dir.path().join("collision_labels.npz");
        let mut flags = vec![vec![false; GRID]; 2];
        flags[1] = vec![false; np * GRID];
        flags[1][GRID + cell] = true;
        write_collision_labels(&cpath, &flags).unwrap();
        let e = decode_object_grasps(&path, Some((&cpath, 0)), &pose, 7, 0.2, |_| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("arr_0") && e.contains("expected [2"), "{e}");
        let mut n = 0;
        decode_object_grasps(&path, Some((&cpath, 1)), &pose, 7, 0.2, |_| n += 1).unwrap();
        assert_eq!(n, 0);
        // Truncated archive.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let e = decode_object_grasps(&path, None, &pose, 7, 0.2, |_| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("000_labels.npz"), "{e}");
        assert!(
            decode_object_grasps(&dir.path().join("nope.npz"), None, &pose, 7, 0.2, |_| {})
                .unwrap_err()
                .to_string()
                .contains("missing")
        );
    }
}
