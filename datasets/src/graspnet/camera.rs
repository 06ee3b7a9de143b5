//! One camera of one GraspNet scene: `scenes/scene_XXXX/<camera>/` with `rgb/NNNN.png`,
//! `depth/NNNN.png` (uint16 millimetres), `camK.npy` (3x3), `camera_poses.npy` (N x 4 x 4)
//! and `cam0_wrt_table.npy` (4x4).

use std::path::{Path, PathBuf};

use super::npy::read_float_array;
use super::scene::read_meta;
use crate::DatasetError;

/// The two cameras of GraspNet-1Billion; a scene holds a folder per camera. The Kinect is the
/// default: GAS and the custom set use it only.
#[derive(Clone, Copy, Debug, Default, serde::Deserialize, serde::Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Camera {
    #[default]
    Kinect,
    Realsense,
}

impl Camera {
    /// The camera's folder in a scene (`kinect`, `realsense`).
    pub fn dir_name(self) -> &'static str {
        match self {
            Camera::Kinect => "kinect",
            Camera::Realsense => "realsense",
        }
    }
}

/// An 8-bit RGB image, row-major, 3 bytes a pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// A depth image, row-major, one u16 a pixel in millimetres (0 = no reading).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u16>,
}

/// The files of one camera of one scene, opened and checked.
#[derive(Clone, Debug)]
pub struct SceneCamera {
    pub dir: PathBuf,
    /// `kinect` or `realsense`.
    pub camera: String,
    /// 3x3 intrinsics, row-major, pixels.
    pub intrinsics: [f64; 9],
    /// Per frame: the camera pose relative to frame 0's camera, 4x4 row-major, metres.
    pub camera_poses: Vec<[f64; 16]>,
    /// Frame 0's camera pose in the table frame, when the scene has `cam0_wrt_table.npy`.
    pub cam0_wrt_table: Option<[f64; 16]>,
    /// The frame numbers that have an RGB image, ascending.
    pub frames: Vec<u32>,
}

impl SceneCamera {
    /// Opens `scene_dir/camera`, reading its calibration and listing its frames.
    pub fn open(scene_dir: &Path, camera: &str) -> Result<Self, DatasetError> {
        let dir = scene_dir.join(camera);
        if !dir.is_dir() {
            return Err(DatasetError::invalid(
                &dir,
                format!(
                    "no such camera directory (expected a GraspNet scene with a `{camera}/` folder)"
                ),
            ));
        }
        let k_path = dir.join("camK.npy");
        let k = read_float_array(&k_path)?;
        if k.shape != [3, 3] {
            return Err(DatasetError::invalid(
                &k_path,
                format!("expected shape [3, 3], found {:?}", k.shape),
            ));
        }
        let poses_path = dir.join("camera_poses.npy");
        let poses = read_float_array(&poses_path)?;
        if poses.shape.len() != 3 || poses.shape[1..] != [4, 4] {
            return Err(DatasetError::invalid(
                &poses_path,
                format!("expected shape [N, 4, 4], found {:?}", poses.shape),
            ));
        }
        let camera_poses = poses
            .data
            .chunks_exact(16)
            .map(|c| c.try_into().expect("chunk of 16"))
            .collect();
        let table_path = dir.join("cam0_wrt_table.npy");
        let cam0_wrt_table = if table_path.exists() {
            let t = read_float_array(&table_path)?;
            if t.shape != [4, 4] {
                return Err(DatasetError::invalid(
                    &table_path,
                    format!("expected shape [4, 4], found {:?}", t.shape),
                ));
            }
            Some(t.data.try_into().expect("16 values"))
        } else {
            None
        };
        let rgb_dir = dir.join("rgb");
        let mut frames = Vec::new();
        let entries = std::fs::read_dir(&rgb_dir).map_err(|e| DatasetError::io(&rgb_dir, e))?;
        for entry in entries {
            let entry = entry.map_err(|e| DatasetError::io(&rgb_dir, e))?;
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if let Some(stem) = name.strip_suffix(".png") {
                if let Ok(n) = stem.parse::<u32>() {
                    frames.push(n);
                }
            }
        }
        frames.sort_unstable();
        if frames.is_empty() {
            return Err(DatasetError::invalid(
                &rgb_dir,
                "no frames (expected files named NNNN.png)",
            ));
        }
        Ok(Self {
            dir,
            camera: camera.to_string(),
            intrinsics: k.data.try_into().expect("9 values"),
            camera_poses,
            cam0_wrt_table,
            frames,
        })
    }

    pub fn rgb_path(&self, frame: u32) -> PathBuf {
        self.dir.join("rgb").join(format!("{frame:04}.png"))
    }

    pub fn depth_path(&self, frame: u32) -> PathBuf {
        self.dir.join("depth").join(format!("{frame:04}.png"))
    }

    pub fn read_rgb(&self, frame: u32) -> Result<RgbImage, DatasetError> {
        read_rgb_png(&self.rgb_path(frame))
    }

    pub fn meta_path(&self, frame: u32) -> PathBuf {
        self.dir.join("meta").join(format!("{frame:04}.mat"))
    }

    /// Reads `depth/NNNN.png` in millimetres. Where the scene has `meta/NNNN.mat` (GraspNet's
    /// always do) it is read and checked first, since it says how to read the depth: its
    /// `intrinsic_matrix` must agree with `camK.npy` within half a pixel, and depth in other
    /// units (`factor_depth` other than 1000 per metre) is converted to millimetres.
    pub fn read_depth(&self, frame: u32) -> Result<DepthImage, DatasetError> {
        let mut depth = read_depth_png(&self.depth_path(frame))?;
        let meta_path = self.meta_path(frame);
        if !meta_path.exists() {
            return Ok(depth);
        }
        let meta = read_meta(&meta_path)?;
        if let Some(i) =
            (0..9).find(|&i| (meta.intrinsic_matrix[i] - self.intrinsics[i]).abs() > 0.5)
        {
            return Err(DatasetError::invalid(
                &meta_path,
                format!(
                    "its intrinsic_matrix {:?} disagrees with {} {:?} (entry {i}): the scene's \
                     calibration is inconsistent; regenerate the scene or correct one of the two",
                    meta.intrinsic_matrix,
                    self.dir.join("camK.npy").display(),
                    self.intrinsics
                ),
            ));
        }
        if meta.factor_depth != 1000.0 {
            let to_mm = 1000.0 / meta.factor_depth;
            for d in &mut depth.data {
                *d = (*d as f64 * to_mm).round().min(u16::MAX as f64) as u16;
            }
        }
        Ok(depth)
    }

    /// The camera pose of `frame` in the table frame (or relative to frame 0's camera when the
    /// scene has no `cam0_wrt_table.npy`), 4x4 row-major, metres.
    pub fn pose(&self, frame: u32) -> Result<[f64; 16], DatasetError> {
        let pose = self.camera_poses.get(frame as usize).ok_or_else(|| {
            DatasetError::invalid(
                self.dir.join("camera_poses.npy"),
                format!(
                    "holds {} poses, frame {frame} has none",
                    self.camera_poses.len()
                ),
            )
        })?;
        Ok(match &self.cam0_wrt_table {
            Some(t) => mat4_mul(t, pose),
            None => *pose,
        })
    }
}

fn mat4_mul(a: &[f64; 16], b: &[f64; 16]) -> [f64; 16] {
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = (0..4).map(|k| a[r * 4 + k] * b[k * 4 + c]).sum();
        }
    }
    out
}

fn open_png(path: &Path) -> Result<image::DynamicImage, DatasetError> {
    let reader = image::ImageReader::open(path).map_err(|e| DatasetError::io(path, e))?;
    let mut reader = reader;
    reader.set_format(image::ImageFormat::Png);
    reader
        .decode()
        .map_err(|e| DatasetError::invalid(path, format!("not a readable PNG: {e}")))
}

/// Reads an 8-bit RGB PNG (RGBA and grey are converted; 16-bit is refused).
pub fn read_rgb_png(path: &Path) -> Result<RgbImage, DatasetError> {
    let img = open_png(path)?;
    let img = match img {
        image::DynamicImage::ImageRgb8(i) => i,
        image::DynamicImage::ImageRgba8(_) | image::DynamicImage::ImageLuma8(_) => img.to_rgb8(),
        other => {
            return Err(DatasetError::invalid(
                path,
                format!("expected an 8-bit RGB image, found {:?}", other.color()),
            ));
        }
    };
    Ok(RgbImage {
        width: img.width(),
        height: img.height(),
        data: img.into_raw(),
    })
}

/// Reads a 16-bit single-channel depth PNG (millimetres).
pub fn read_depth_png(path: &Path) -> Result<DepthImage, DatasetError> {
    match open_png(path)? {
        image::DynamicImage::ImageLuma16(i) => Ok(DepthImage {
            width: i.width(),
            height: i.height(),
            data: i.into_raw(),
        }),
        other => Err(DatasetError::invalid(
            path,
            format!(
                "expected a 16-bit single-channel depth image, found {:?}",
                other.color()
            ),
        )),
    }
}
