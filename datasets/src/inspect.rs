//! `inspect`: counts and statistics of a shard directory (or one shard), and a contact sheet
//! PNG of task images with their masks overlaid in red.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::DatasetError;
use crate::gas::shards::{MANIFEST_NAME, for_each_task, read_manifest, sha256_file};

/// Per split statistics.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct SplitStats {
    pub tasks: u64,
    pub images: u64,
    pub scenes: BTreeSet<u32>,
    pub objects: BTreeSet<u32>,
    pub task_names: BTreeSet<String>,
    /// Mean fraction of the image the masks cover.
    pub mean_mask_fraction: f64,
    pub min_mask_fraction: f64,
}

/// What `inspect` found.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    pub shards: Vec<String>,
    pub splits: BTreeMap<String, SplitStats>,
    /// Shards whose sha256 differs from the manifest's.
    pub checksum_mismatches: Vec<String>,
    pub contact_sheet: Option<PathBuf>,
}

/// The shard files of `path`: the manifest's list for a directory with one, else every
/// `*.parquet` in the directory, or the file itself.
pub fn shard_files(
    path: &Path,
) -> Result<(Vec<PathBuf>, Option<crate::gas::shards::Manifest>), DatasetError> {
    if path.is_file() {
        return Ok((vec![path.to_path_buf()], None));
    }
    if path.join(MANIFEST_NAME).is_file() {
        let m = read_manifest(path)?;
        return Ok((
            m.shards.iter().map(|s| path.join(&s.name)).collect(),
            Some(m),
        ));
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| DatasetError::io(path, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(DatasetError::invalid(
            path,
            "no manifest.json and no .parquet shards",
        ));
    }
    Ok((v, None))
}

/// Reads every shard, collects statistics and draws up to `tiles` task images with mask
/// overlays into `sheet` when given: the first image of each task, or, when the manifest says
/// there are fewer tasks than tiles, up to 8 images of each spread over the task.
pub fn inspect(path: &Path, sheet: Option<&Path>, tiles: usize) -> Result<Report, DatasetError> {
    let (files, manifest) = shard_files(path)?;
    let mut report = Report::default();
    let tile_w = 256u32;
    let mut thumbs: Vec<image::RgbImage> = Vec::new();
    // With a manifest the task count is known: a set of few tasks shows several images of each
    // (spread over the task, so support and query alike), one row per task.
    let tasks: usize = manifest
        .as_ref()
        .map_or(0, |m| m.shards.iter().map(|s| s.tasks as usize).sum());
    let per_task = if tasks > 0 {
        (tiles / tasks).clamp(1, 8)
    } else {
        1
    };
    for f in &files {
        report.shards.push(
            f.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        );
        if let Some(m) = &manifest {
            let name = f
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            if let Some(e) = m.shards.iter().find(|s| s.name == name)
                && sha256_file(f)? != e.sha256
            {
                report.checksum_mismatches.push(name);
            }
        }
        for_each_task(f, |task| {
            let st = report.splits.entry(task.split.clone()).or_default();
            st.tasks += 1;
            st.task_names.insert(task.task_name.clone());
            for im in &task.images {
                st.images += 1;
                st.scenes.insert(im.scene);
                st.objects.insert(im.object);
                let frac = im.mask_area as f64 / (im.width as f64 * im.height as f64).max(1.0);
                st.mean_mask_fraction += frac;
                st.min_mask_fraction = if st.images == 1 {
                    frac
                } else {
                    st.min_mask_fraction.min(frac)
                };
            }
            if sheet.is_some() {
                let n = task.images.len();
                for j in 0..per_task.min(n) {
                    if thumbs.len() < tiles {
                        let index = j * n / per_task.min(n);
                        thumbs.push(thumbnail(f, &task, index, tile_w)?);
                    }
                }
            }
            Ok(())
        })?;
    }
    for st in report.splits.values_mut() {
        if st.images > 0 {
            st.mean_mask_fraction /= st.images as f64;
        }
    }
    if let Some(sheet) = sheet {
        let cols = if per_task > 1 { per_task } else { 6 };
        let cols = (cols as u32).min(thumbs.len().max(1) as u32);
        let th = thumbs.iter().map(|t| t.height()).max().unwrap_or(1);
        let rows = (thumbs.len() as u32).div_ceil(cols).max(1);
        let mut canvas = image::RgbImage::from_pixel(
            cols * (tile_w + 4) + 4,
            rows * (th + 4) + 4,
            image::Rgb([255, 255, 255]),
        );
        for (i, t) in thumbs.iter().enumerate() {
            let (c, r) = (i as u32 % cols, i as u32 / cols);
            image::imageops::overlay(
                &mut canvas,
                t,
                (4 + c * (tile_w + 4)) as i64,
                (4 + r * (th + 4)) as i64,
            );
        }
        canvas
            .save_with_format(sheet, image::ImageFormat::Png)
            .map_err(|e| DatasetError::invalid(sheet, format!("cannot write PNG: {e}")))?;
        report.contact_sheet = Some(sheet.to_path_buf());
    }
    Ok(report)
}

/// Image `index` of `task` with its mask in red, `tile_w` pixels wide.
fn thumbnail(
    f: &Path,
    task: &crate::gas::shards::Task,
    index: usize,
    tile_w: u32,
) -> Result<image::RgbImage, DatasetError> {
    let im = &task.images[index];
    let what = format!("task {} image {index}", task.task_id);
    let rgb = image::load_from_memory_with_format(&im.image_png, image::ImageFormat::Png)
        .map_err(|e| DatasetError::invalid(f, format!("{what}: image is not a readable PNG: {e}")))?
        .to_rgb8();
    let mask = image::load_from_memory_with_format(&im.mask_png, image::ImageFormat::Png)
        .map_err(|e| DatasetError::invalid(f, format!("{what}: mask is not a readable PNG: {e}")))?
        .to_luma8();
    if rgb.dimensions() != mask.dimensions() {
        return Err(DatasetError::invalid(
            f,
            format!(
                "{what}: image {:?} and mask {:?} differ in size",
                rgb.dimensions(),
                mask.dimensions()
            ),
        ));
    }
    let mut over = rgb;
    for (p, m) in over.pixels_mut().zip(mask.pixels()) {
        if m.0[0] > 127 {
            p.0 = [((p.0[0] as u16 + 255) / 2) as u8, p.0[1] / 2, p.0[2] / 2];
        }
    }
    let th = (tile_w as f64 * over.height() as f64 / over.width().max(1) as f64)
        .round()
        .max(1.0) as u32;
    Ok(image::imageops::resize(
        &over,
        tile_w,
        th,
        image::imageops::FilterType::Triangle,
    ))
}
