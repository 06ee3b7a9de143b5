//! A directory of predicted grasp-area masks, as `gasflow bench grasp --masks DIR` reads it and
//! as `gasflow eval` predictions are written for it.
//!
//! `DIR/index.jsonl` holds one JSON object a line (blank lines are ignored):
//!
//! ```json
//! {"scene": 3, "frame": 20, "object": 12, "part": "handle", "mask": "masks/scene_0003_0020_012_handle.png"}
//! ```
//!
//! - `scene`: the scene number (`scenes/scene_0003`).
//! - `frame`: the Kinect frame number (`kinect/depth/0020.png`).
//! - `object`: the **GraspNet object id** (0-based model number): the GAS shard rows' `object`,
//!   a line of `object_id_list.txt`, the label image's value minus 1. (Not the position in the
//!   annotation file.)
//! - `part`: the part the mask is meant to cover (`handle`, `grip`, ... as in the model's
//!   `parts.json`), or `null` for the whole object.
//! - `mask`: a PNG path relative to `DIR` (no absolute path, no `..`), at the frame's size;
//!   a pixel is in the grasp area when any colour channel is non-zero.
//!
//! Each (scene, frame, object, part) may appear once. Other fields (`gasflow eval` adds `task`
//! and `iou`) are ignored.

use gasflow_hand::Mask;
use serde::{Deserialize, Serialize};
use std::path::{Component, Path, PathBuf};

/// The index file's name inside the directory.
pub const INDEX_FILE: &str = "index.jsonl";

/// One line of `index.jsonl` (fields beyond these are ignored).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MaskEntry {
    pub scene: u32,
    pub frame: u32,
    /// GraspNet object id (0-based), as the GAS shards number objects.
    pub object: u32,
    /// Part name, `None` (JSON `null`) for the whole object.
    pub part: Option<String>,
    /// PNG path relative to the directory.
    pub mask: String,
}

/// Reading or writing a mask directory failed.
#[derive(Debug, thiserror::Error)]
pub enum MaskIndexError {
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}:{line}: {reason}", .path.display())]
    BadLine {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("{}: {reason}", .path.display())]
    BadMask { path: PathBuf, reason: String },
}

/// A read index: the directory and its entries, in file order.
#[derive(Clone, Debug, PartialEq)]
pub struct MaskIndex {
    pub dir: PathBuf,
    pub entries: Vec<MaskEntry>,
}

fn relative_ok(p: &str) -> bool {
    let path = Path::new(p);
    !p.is_empty()
        && path
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

/// Reads `dir/index.jsonl`. Every line is checked (JSON, fields, a relative mask path without
/// `..`, no duplicate target); the PNGs are read later, by [`MaskIndex::load`].
pub fn read_mask_index(dir: &Path) -> Result<MaskIndex, MaskIndexError> {
    let path = dir.join(INDEX_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| MaskIndexError::Io {
        path: path.clone(),
        source,
    })?;
    let mut entries: Vec<MaskEntry> = Vec::new();
    let mut seen = std::collections::HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let bad = |reason: String| MaskIndexError::BadLine {
            path: path.clone(),
            line: line_no,
            reason,
        };
        let e: MaskEntry = serde_json::from_str(line).map_err(|e| {
            bad(format!(
                "expected {{\"scene\": u32, \"frame\": u32, \"object\": u32, \"part\": string|null, \"mask\": \"relative/path.png\"}}: {e}"
            ))
        })?;
        if !relative_ok(&e.mask) {
            return Err(bad(format!(
                "mask `{}` must be a path relative to the directory, without `..`",
                e.mask
            )));
        }
        if e.part.as_deref().is_some_and(|p| p.trim().is_empty()) {
            return Err(bad("part must be a part name or null".into()));
        }
        let key = (e.scene, e.frame, e.object, e.part.clone());
        if let Some(first) = seen.insert(key, line_no) {
            return Err(bad(format!(
                "scene {} frame {} object {} part {:?} is already on line {first}",
                e.scene, e.frame, e.object, e.part
            )));
        }
        entries.push(e);
    }
    Ok(MaskIndex {
        dir: dir.to_path_buf(),
        entries,
    })
}

impl MaskIndex {
    /// Where an entry's PNG lies.
    pub fn mask_path(&self, e: &MaskEntry) -> PathBuf {
        self.dir.join(&e.mask)
    }

    /// Reads an entry's mask and checks it is `width x height` (the frame's size).
    pub fn load(&self, e: &MaskEntry, width: u32, height: u32) -> Result<Mask, MaskIndexError> {
        let path = self.mask_path(e);
        let img = image::open(&path).map_err(|err| MaskIndexError::BadMask {
            path: path.clone(),
            reason: format!("not a readable PNG: {err}"),
        })?;
        let m = Mask::from_image(&img);
        if (m.width, m.height) != (width, height) {
            return Err(MaskIndexError::BadMask {
                path,
                reason: format!(
                    "the mask is {}x{}, the frame is {width}x{height}",
                    m.width, m.height
                ),
            });
        }
        Ok(m)
    }
}

/// Writes a mask directory: each [`MaskWriter::add`] writes one PNG (0 / 255) under
/// `masks/` and one index line; [`MaskWriter::finish`] writes `index.jsonl`.
pub struct MaskWriter {
    dir: PathBuf,
    entries: Vec<MaskEntry>,
}

impl MaskWriter {
    /// Creates `dir` and `dir/masks`.
    pub fn create(dir: &Path) -> Result<MaskWriter, MaskIndexError> {
        let masks = dir.join("masks");
        std::fs::create_dir_all(&masks).map_err(|source| MaskIndexError::Io {
            path: masks,
            source,
        })?;
        Ok(MaskWriter {
            dir: dir.to_path_buf(),
            entries: Vec::new(),
        })
    }

    /// Writes `mask` as the prediction for (scene, frame, object, part) and returns its entry.
    pub fn add(
        &mut self,
        scene: u32,
        frame: u32,
        object: u32,
        part: Option<&str>,
        mask: &Mask,
    ) -> Result<&MaskEntry, MaskIndexError> {
        let name = format!(
            "masks/scene_{scene:04}_{frame:04}_{object:03}_{}.png",
            part.unwrap_or("object")
        );
        let path = self.dir.join(&name);
        let bad = |reason: String| MaskIndexError::BadMask {
            path: path.clone(),
            reason,
        };
        if !relative_ok(&name) || part.is_some_and(|p| p.contains(['/', '\\'])) {
            return Err(bad("the part name must not hold a path separator".into()));
        }
        if mask.data.len() != mask.width as usize * mask.height as usize {
            return Err(bad(format!(
                "{} bytes for a {}x{} mask",
                mask.data.len(),
                mask.width,
                mask.height
            )));
        }
        let bytes: Vec<u8> = mask
            .data
            .iter()
            .map(|&v| if v != 0 { 255 } else { 0 })
            .collect();
        image::GrayImage::from_raw(mask.width, mask.height, bytes)
            .ok_or_else(|| bad("bad size".into()))?
            .save_with_format(&path, image::ImageFormat::Png)
            .map_err(|e| bad(format!("cannot write PNG: {e}")))?;
        self.entries.push(MaskEntry {
            scene,
            frame,
            object,
            part: part.map(str::to_string),
            mask: name,
        });
        Ok(self.entries.last().expect("just pushed"))
    }

    /// Writes `index.jsonl` and returns its path.
    pub fn finish(self) -> Result<PathBuf, MaskIndexError> {
        let path = self.dir.join(INDEX_FILE);
        let mut text = String::new();
        for e in &self.entries {
            text.push_str(&serde_json::to_string(e).expect("serialisable"));
            text.push('\n');
        }
        std::fs::write(&path, text).map_err(|source| MaskIndexError::Io {
            path: path.clone(),
            source,
        })?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(w: u32, h: u32) -> Mask {
        let mut data = vec![0u8; (w * h) as usize];
        data[(h / 2 * w + w / 2) as usize] = 1;
        Mask {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn written_masks_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = MaskWriter::create(dir.path()).unwrap();
        w.add(3, 20, 12, Some("handle"), &square(8, 6)).unwrap();
        w.add(3, 20, 5, None, &square(8, 6)).unwrap();
        w.finish().unwrap();
        let index = read_mask_index(dir.path()).unwrap();
        assert_eq!(index.entries.len(), 2);
        assert_eq!(index.entries[0].part.as_deref(), Some("handle"));
        assert_eq!(index.entries[1].part, None);
        let m = index.load(&index.entries[0], 8, 6).unwrap();
        assert_eq!(m.area(), 1);
        let e = index.load(&index.entries[0], 16, 6).unwrap_err();
        assert!(
            e.to_string().contains("the mask is 8x6, the frame is 16x6"),
            "{e}"
        );
    }

    #[test]
    fn bad_lines_name_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let write = |text: &str| std::fs::write(dir.path().join(INDEX_FILE), text).unwrap();
        let ok = r#"{"scene": 0, "frame": 0, "object": 1, "part": null, "mask": "a.png"}"#;
        for (text, needle) in [
            (format!("{ok}\n\n{{\"scene\": 0}}"), ":3:"),
            (
                r#"{"scene": 0, "frame": 0, "object": 1, "part": null, "mask": "../a.png"}"#.into(),
                "relative",
            ),
            (
                r#"{"scene": 0, "frame": 0, "object": 1, "part": null, "mask": "/a.png"}"#.into(),
                "relative",
            ),
            (format!("{ok}\n{ok}"), "already on line 1"),
            (
                r#"{"scene": 0, "frame": 0, "object": 1, "part": null}"#.into(),
                "missing field `mask`",
            ),
            (
                r#"{"scene": -1, "frame": 0, "object": 1, "part": null, "mask": "a.png"}"#.into(),
                ":1:",
            ),
        ] {
            write(&text);
            let e = read_mask_index(dir.path()).unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
        // The lines `gasflow eval --masks-out` writes carry `task` and `iou` too.
        write(&format!(
            "{ok}\n{}",
            r#"{"scene": 0, "frame": 1, "object": 1, "part": "handle", "mask": "b.png", "task": "cup_handle/0", "iou": 0.8}"#
        ));
        assert_eq!(read_mask_index(dir.path()).unwrap().entries.len(), 2);
        write(ok);
        let index = read_mask_index(dir.path()).unwrap();
        // A missing PNG is an error naming the file, not a panic.
        let e = index.load(&index.entries[0], 8, 6).unwrap_err().to_string();
        assert!(e.contains("a.png"), "{e}");
        // So is a missing index.
        let e = read_mask_index(&dir.path().join("nowhere"))
            .unwrap_err()
            .to_string();
        assert!(e.contains(INDEX_FILE), "{e}");
    }
}
