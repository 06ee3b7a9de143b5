//! Small generated tasks for tests and benchmarks (no data set needed).
//!
//! Each task is one "tool": a body rectangle with a grip (a thinner rectangle attached on one
//! side); the grip is the grasp area. Colours and the grip's side are fixed per task, position
//! and proportions vary per image, over a noisy background with a distractor blob. All tasks
//! share the structure (find the grip of the tool) and differ in what the grip looks like, so
//! a meta-initialisation has something to learn that random weights do not know.

use image::{GrayImage, Luma, Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::task::Task;

/// What to generate.
#[derive(Debug, Clone)]
pub struct SyntheticTasks {
    /// Number of tasks.
    pub tasks: usize,
    /// Images (and masks) per task (the paper's code: 10).
    pub images_per_task: usize,
    /// Square image side, pixels.
    pub size: u32,
}

impl Default for SyntheticTasks {
    fn default() -> Self {
        Self {
            tasks: 8,
            images_per_task: 10,
            size: 32,
        }
    }
}

/// Writes generated tasks (9 images each, `size` x `size`) as a GAS shard directory: one
/// `train`, `val` and `test` shard with `tasks[0]`, `tasks[1]` and `tasks[2]` tasks (seeds 1,
/// 2, 3), and the manifest. For tests and benchmarks of the shard readers and of training.
pub fn write_shards(
    dir: &std::path::Path,
    size: u32,
    tasks: [usize; 3],
) -> Result<(), crate::FewshotError> {
    use gasflow_datasets::gas::shards;
    std::fs::create_dir_all(dir).map_err(crate::FewshotError::io(dir))?;
    let mut entries = Vec::new();
    for (i, (split, n)) in ["train", "val", "test"].iter().zip(tasks).enumerate() {
        let name = format!("{split}-00000.parquet");
        let path = dir.join(&name);
        let mut writer = shards::ShardWriter::create(&path)?;
        let spec = SyntheticTasks {
            tasks: n,
            images_per_task: 9,
            size,
        };
        for (t, task) in generate_tasks(&spec, i as u64 + 1).iter().enumerate() {
            let images = task
                .images
                .iter()
                .zip(&task.masks)
                .enumerate()
                .map(|(k, (im, m))| shards::TaskImage {
                    scene: t as u32,
                    frame: k as u32 * 20,
                    object: 0,
                    camera: "kinect".into(),
                    width: im.width(),
                    height: im.height(),
                    intrinsics: [0.0; 9],
                    camera_pose: [0.0; 16],
                    image_png: shards::encode_rgb_png(im.width(), im.height(), im.as_raw()),
                    mask_png: shards::encode_gray_png(m.width(), m.height(), m.as_raw()),
                    mask_area: m.as_raw().iter().filter(|&&v| v > 0).count() as u32,
                })
                .collect();
            writer.write_task(&shards::Task {
                task_id: format!("scene_{t:04}/obj_000"),
                split: split.to_string(),
                task_name: "grasp_area".into(),
                images,
            })?;
        }
        let (rows, n_tasks) = (writer.rows, writer.tasks);
        writer.finish()?;
        entries.push(shards::ShardEntry {
            name,
            split: split.to_string(),
            rows,
            tasks: n_tasks,
            sha256: shards::sha256_file(&path)?,
        });
    }
    shards::write_manifest(
        dir,
        &shards::Manifest {
            format: shards::MANIFEST_FORMAT.into(),
            source: serde_json::json!({ "generator": "gasflow_fewshot::synthetic" }),
            shards: entries,
        },
    )?;
    Ok(())
}

/// Generate tasks; the same `seed` gives the same tasks.
pub fn generate_tasks(spec: &SyntheticTasks, seed: u64) -> Vec<Task> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..spec.tasks)
        .map(|t| generate_task(spec, &mut rng, format!("synthetic-{seed}-{t}")))
        .collect()
}

fn colour(rng: &mut impl Rng) -> [u8; 3] {
    [
        rng.random_range(40..255),
        rng.random_range(40..255),
        rng.random_range(40..255),
    ]
}

fn generate_task(spec: &SyntheticTasks, rng: &mut impl Rng, name: String) -> Task {
    let body_colour = colour(rng);
    let grip_colour = loop {
        let c = colour(rng);
        let d: i32 = (0..3)
            .map(|i| (c[i] as i32 - body_colour[i] as i32).abs())
            .sum();
        if d > 120 {
            break c;
        }
    };
    let side = rng.random_range(0..4u8); // 0 left, 1 right, 2 top, 3 bottom
    let s = spec.size as i32;
    let mut images = Vec::with_capacity(spec.images_per_task);
    let mut masks = Vec::with_capacity(spec.images_per_task);
    for _ in 0..spec.images_per_task {
        let bg = [
            rng.random_range(0..60u8),
            rng.random_range(0..60u8),
            rng.random_range(0..60u8),
        ];
        let mut image = RgbImage::from_fn(spec.size, spec.size, |_, _| {
            Rgb(bg.map(|c| c.saturating_add(rng.random_range(0..20))))
        });
        let mut mask = GrayImage::new(spec.size, spec.size);
        // Body: 30-45 % of the side; grip: 20-35 % long, 10-18 % thick, centred on the side.
        let bw = (s as f32 * rng.random_range(0.30..0.45)) as i32;
        let bh = (s as f32 * rng.random_range(0.30..0.45)) as i32;
        let gl = ((s as f32 * rng.random_range(0.20..0.35)) as i32).max(2);
        let gt = ((s as f32 * rng.random_range(0.10..0.18)) as i32).max(2);
        let (gw, gh) = if side < 2 { (gl, gt) } else { (gt, gl) };
        let (total_w, total_h) = if side < 2 {
            (bw + gw, bh)
        } else {
            (bw, bh + gh)
        };
        let x0 = rng.random_range(0..=(s - total_w).max(0));
        let y0 = rng.random_range(0..=(s - total_h).max(0));
        let (body, grip) = match side {
            0 => ((x0 + gw, y0, bw, bh), (x0, y0 + (bh - gh) / 2, gw, gh)),
            1 => ((x0, y0, bw, bh), (x0 + bw, y0 + (bh - gh) / 2, gw, gh)),
            2 => ((x0, y0 + gh, bw, bh), (x0 + (bw - gw) / 2, y0, gw, gh)),
            _ => ((x0, y0, bw, bh), (x0 + (bw - gw) / 2, y0 + bh, gw, gh)),
        };
        // A distractor blob in a third colour, drawn first so the tool covers it.
        let (dx, dy) = (rng.random_range(0..s), rng.random_range(0..s));
        let dr = (s / 10).max(1);
        let dc = colour(rng);
        for y in (dy - dr).max(0)..(dy + dr).min(s) {
            for x in (dx - dr).max(0)..(dx + dr).min(s) {
                image.put_pixel(x as u32, y as u32, Rgb(dc));
            }
        }
        let mut fill = |(x, y, w, h): (i32, i32, i32, i32), c: [u8; 3], is_grip: bool| {
            for yy in y.max(0)..(y + h).min(s) {
                for xx in x.max(0)..(x + w).min(s) {
                    image.put_pixel(xx as u32, yy as u32, Rgb(c));
                    mask.put_pixel(xx as u32, yy as u32, Luma([if is_grip { 255 } else { 0 }]));
                }
            }
        };
        fill(body, body_colour, false);
        fill(grip, grip_colour, true);
        images.push(image);
        masks.push(mask);
    }
    Task {
        name,
        images,
        masks,
        split: crate::task::Split::Paper,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tasks_are_valid_and_reproducible() {
        let spec = SyntheticTasks {
            tasks: 4,
            images_per_task: 9,
            size: 40,
        };
        let a = generate_tasks(&spec, 3);
        let b = generate_tasks(&spec, 3);
        assert_eq!(a.len(), 4);
        for (ta, tb) in a.iter().zip(&b) {
            ta.validate().unwrap();
            assert_eq!(ta.images.len(), 9);
            assert_eq!(ta.images[0].as_raw(), tb.images[0].as_raw());
            assert_eq!(ta.masks[8].as_raw(), tb.masks[8].as_raw());
        }
        assert_ne!(
            a[0].images[0].as_raw(),
            generate_tasks(&spec, 4)[0].images[0].as_raw()
        );
    }
}
