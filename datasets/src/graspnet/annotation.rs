//! `annotations/NNNN.xml`: the objects of one frame with their poses in that frame's camera
//! frame. graspnetAPI's `xmlReader` reads the children of each `<obj>` by position:
//! `obj_id`, `obj_name`, `obj_path`, `pos_in_world` ("x y z", metres), `ori_in_world`
//! ("w x y z" quaternion), so the writer keeps that order.

use std::path::Path;

use crate::DatasetError;

/// One object of an annotation file.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectAnnotation {
    /// 0-based GraspNet object id (the `models/NNN` number).
    pub obj_id: u32,
    /// Translation in the camera frame, metres.
    pub position: [f64; 3],
    /// Unit quaternion (w, x, y, z).
    pub orientation: [f64; 4],
}

impl ObjectAnnotation {
    /// The pose as a 4x4 row-major matrix.
    pub fn pose(&self) -> [f64; 16] {
        let r = quat_to_matrix(self.orientation);
        let t = self.position;
        [
            r[0], r[1], r[2], t[0], r[3], r[4], r[5], t[1], r[6], r[7], r[8], t[2], 0.0, 0.0, 0.0,
            1.0,
        ]
    }
}

/// Rotation matrix (row-major) of a quaternion (w, x, y, z), normalised first.
pub fn quat_to_matrix(q: [f64; 4]) -> [f64; 9] {
    let n = (q.iter().map(|v| v * v).sum::<f64>()).sqrt().max(1e-300);
    let [w, x, y, z] = q.map(|v| v / n);
    [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - z * w),
        2.0 * (x * z + y * w),
        2.0 * (x * y + z * w),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - x * w),
        2.0 * (x * z - y * w),
        2.0 * (y * z + x * w),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

/// Quaternion (w, x, y, z) of a row-major rotation matrix.
pub fn matrix_to_quat(r: &[f64; 9]) -> [f64; 4] {
    let tr = r[0] + r[4] + r[8];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (r[7] - r[5]) / s,
            (r[2] - r[6]) / s,
            (r[3] - r[1]) / s,
        ]
    } else if r[0] > r[4] && r[0] > r[8] {
        let s = (1.0 + r[0] - r[4] - r[8]).sqrt() * 2.0;
        [
            (r[7] - r[5]) / s,
            0.25 * s,
            (r[1] + r[3]) / s,
            (r[2] + r[6]) / s,
        ]
    } else if r[4] > r[8] {
        let s = (1.0 + r[4] - r[0] - r[8]).sqrt() * 2.0;
        [
            (r[2] - r[6]) / s,
            (r[1] + r[3]) / s,
            0.25 * s,
            (r[5] + r[7]) / s,
        ]
    } else {
        let s = (1.0 + r[8] - r[0] - r[4]).sqrt() * 2.0;
        [
            (r[3] - r[1]) / s,
            (r[2] + r[6]) / s,
            (r[5] + r[7]) / s,
            0.25 * s,
        ]
    };
    if q[0] < 0.0 { q.map(|v| -v) } else { q }
}

/// Reads an annotation file.
pub fn read_annotations(path: &Path) -> Result<Vec<ObjectAnnotation>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    let bad = |what: String| DatasetError::invalid(path, what);
    let doc =
        roxmltree::Document::parse(&text).map_err(|e| bad(format!("not well-formed XML: {e}")))?;
    let mut out = Vec::new();
    for obj in doc.root_element().children().filter(|n| n.is_element()) {
        if obj.tag_name().name() != "obj" {
            return Err(bad(format!(
                "unexpected element <{}>, expected <obj>",
                obj.tag_name().name()
            )));
        }
        let field = |name: &str| -> Result<&str, DatasetError> {
            obj.children()
                .find(|c| c.is_element() && c.tag_name().name() == name)
                .and_then(|c| c.text())
                .map(str::trim)
                .ok_or_else(|| bad(format!("<obj> #{} has no <{name}> text", out.len())))
        };
        let id_text = field("obj_id")?;
        let obj_id = id_text.parse::<u32>().map_err(|_| {
            bad(format!(
                "<obj_id> `{id_text}` is not a non-negative integer"
            ))
        })?;
        let floats = |name: &str, n: usize| -> Result<Vec<f64>, DatasetError> {
            let t = field(name)?;
            let v: Vec<f64> = t
                .split_whitespace()
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(|_| bad(format!("<{name}> `{t}` is not {n} numbers")))?;
            if v.len() != n || v.iter().any(|x| !x.is_finite()) {
                return Err(bad(format!("<{name}> `{t}` is not {n} finite numbers")));
            }
            Ok(v)
        };
        let p = floats("pos_in_world", 3)?;
        let q = floats("ori_in_world", 4)?;
        if q.iter().map(|v| v * v).sum::<f64>() < 1e-12 {
            return Err(bad(format!(
                "<ori_in_world> of object {obj_id} is a zero quaternion"
            )));
        }
        out.push(ObjectAnnotation {
            obj_id,
            position: [p[0], p[1], p[2]],
            orientation: [q[0], q[1], q[2], q[3]],
        });
    }
    Ok(out)
}

/// Writes an annotation file in GraspNet's layout (children in `xmlReader`'s positional order).
pub fn write_annotations(path: &Path, objects: &[ObjectAnnotation]) -> Result<(), DatasetError> {
    let mut s = String::from("<?xml version=\"1.0\" ?>\n<scene>\n");
    for o in objects {
        let [x, y, z] = o.position;
        let [qw, qx, qy, qz] = o.orientation;
        s.push_str(&format!(
            "  <obj>\n    <obj_id>{id}</obj_id>\n    <obj_name>{id:03}.ply</obj_name>\n    <obj_path>models/{id:03}/nontextured.ply</obj_path>\n    <pos_in_world>{x:.9} {y:.9} {z:.9}</pos_in_world>\n    <ori_in_world>{qw:.9} {qx:.9} {qy:.9} {qz:.9}</ori_in_world>\n  </obj>\n",
            id = o.obj_id
        ));
    }
    s.push_str("</scene>\n");
    std::fs::write(path, s).map_err(|e| DatasetError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_round_trip() {
        for q in [
            [1.0, 0.0, 0.0, 0.0],
            [0.5, 0.5, -0.5, 0.5],
            [0.1, 0.9, 0.3, -0.2],
            [0.0, 0.0, 1.0, 0.0],
        ] {
            let n = (q.iter().map(|v: &f64| v * v).sum::<f64>()).sqrt();
            let q = q.map(|v| v / n);
            let back = matrix_to_quat(&quat_to_matrix(q));
            let sign = if (back[0] * q[0] + back[1] * q[1] + back[2] * q[2] + back[3] * q[3]) < 0.0
            {
                -1.0
            } else {
                1.0
            };
            for k in 0..4 {
                assert!((back[k] * sign - q[k]).abs() < 1e-9, "{q:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn read_write_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("0000.xml");
        let objs = vec![ObjectAnnotation {
            obj_id: 3,
            position: [0.1, -0.2, 0.7],
            orientation: [1.0, 0.0, 0.0, 0.0],
        }];
        write_annotations(&p, &objs).unwrap();
        assert_eq!(read_annotations(&p).unwrap(), objs);
        std::fs::write(&p, "<scene><obj><obj_id>x</obj_id></obj></scene>").unwrap();
        let e = read_annotations(&p).unwrap_err().to_string();
        assert!(e.contains("0000.xml") && e.contains("obj_id"), "{e}");
        std::fs::write(&p, "<scene><obj>").unwrap();
        assert!(
            read_annotations(&p)
                .unwrap_err()
                .to_string()
                .contains("XML")
        );
    }
}
