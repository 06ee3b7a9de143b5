//! GAS shards: Parquet files with one row group per task and one row per image, PNG-encoded
//! image and mask, plus a `manifest.json` (shard names, row counts, sha256). Readers stream
//! row group by row group; a shard whose schema differs from [`schema`] is refused by name.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{
    BinaryBuilder, FixedSizeListBuilder, Float64Builder, StringBuilder, UInt32Builder,
};
use arrow_array::{
    Array, BinaryArray, FixedSizeListArray, Float64Array, RecordBatch, StringArray, UInt32Array,
};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::DatasetError;

/// One image of a task.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskImage {
    pub scene: u32,
    pub frame: u32,
    /// GraspNet object id (0-based).
    pub object: u32,
    pub camera: String,
    pub width: u32,
    pub height: u32,
    /// Row-major 3x3, pixels.
    pub intrinsics: [f64; 9],
    /// Camera to table frame, row-major 4x4, metres.
    pub camera_pose: [f64; 16],
    /// PNG, 8-bit RGB.
    pub image_png: Vec<u8>,
    /// PNG, 8-bit grey, 0 / 255.
    pub mask_png: Vec<u8>,
    /// Mask pixels.
    pub mask_area: u32,
}

/// A few-shot task: images of one object (and one task name) in one scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Task {
    /// `scene_XXXX/obj_NNN` (GAS) or `<task>/<n>` (custom set).
    pub task_id: String,
    /// `train`, `val`, `test` or `custom`.
    pub split: String,
    /// `grasp_area` for GAS; the custom set's task (`cup_handle`, ...).
    pub task_name: String,
    pub images: Vec<TaskImage>,
}

/// The shard schema.
pub fn schema() -> SchemaRef {
    let f64_list =
        |n: i32| DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float64, true)), n);
    Arc::new(Schema::new(vec![
        Field::new("task_id", DataType::Utf8, false),
        Field::new("split", DataType::Utf8, false),
        Field::new("task_name", DataType::Utf8, false),
        Field::new("image_index", DataType::UInt32, false),
        Field::new("scene", DataType::UInt32, false),
        Field::new("frame", DataType::UInt32, false),
        Field::new("object", DataType::UInt32, false),
        Field::new("camera", DataType::Utf8, false),
        Field::new("width", DataType::UInt32, false),
        Field::new("height", DataType::UInt32, false),
        Field::new("intrinsics", f64_list(9), false),
        Field::new("camera_pose", f64_list(16), false),
        Field::new("image", DataType::Binary, false),
        Field::new("mask", DataType::Binary, false),
        Field::new("mask_area", DataType::UInt32, false),
    ]))
}

fn task_batch(task: &Task) -> RecordBatch {
    let mut task_id = StringBuilder::new();
    let mut split = StringBuilder::new();
    let mut task_name = StringBuilder::new();
    let mut idx = UInt32Builder::new();
    let mut scene = UInt32Builder::new();
    let mut frame = UInt32Builder::new();
    let mut object = UInt32Builder::new();
    let mut camera = StringBuilder::new();
    let mut width = UInt32Builder::new();
    let mut height = UInt32Builder::new();
    let mut k = FixedSizeListBuilder::new(Float64Builder::new(), 9)
        .with_field(Arc::new(Field::new("item", DataType::Float64, true)));
    let mut pose = FixedSizeListBuilder::new(Float64Builder::new(), 16)
        .with_field(Arc::new(Field::new("item", DataType::Float64, true)));
    let mut image = BinaryBuilder::new();
    let mut mask = BinaryBuilder::new();
    let mut area = UInt32Builder::new();
    for (i, im) in task.images.iter().enumerate() {
        task_id.append_value(&task.task_id);
        split.append_value(&task.split);
        task_name.append_value(&task.task_name);
        idx.append_value(i as u32);
        scene.append_value(im.scene);
        frame.append_value(im.frame);
        object.append_value(im.object);
        camera.append_value(&im.camera);
        width.append_value(im.width);
        height.append_value(im.height);
        k.values().append_slice(&im.intrinsics);
        k.append(true);
        pose.values().append_slice(&im.camera_pose);
        pose.append(true);
        image.append_value(&im.image_png);
        mask.append_value(&im.mask_png);
        area.append_value(im.mask_area);
    }
    RecordBatch::try_new(
        schema(),
        vec![
            Arc::new(task_id.finish()),
            Arc::new(split.finish()),
            Arc::new(task_name.finish()),
            Arc::new(idx.finish()),
            Arc::new(scene.finish()),
            Arc::new(frame.finish()),
            Arc::new(object.finish()),
            Arc::new(camera.finish()),
            Arc::new(width.finish()),
            Arc::new(height.finish()),
            Arc::new(k.finish()),
            Arc::new(pose.finish()),
            Arc::new(image.finish()),
            Arc::new(mask.finish()),
            Arc::new(area.finish()),
        ],
    )
    .expect("columns match the schema")
}

/// Writes tasks into one shard, one row group per task, under a temporary name that is
/// renamed into place when the file is complete.
pub struct ShardWriter {
    path: PathBuf,
    tmp: PathBuf,
    writer: Option<ArrowWriter<File>>,
    pub rows: u64,
    pub tasks: u64,
}

impl ShardWriter {
    pub fn create(path: &Path) -> Result<Self, DatasetError> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = path.with_file_name(format!(".{name}.tmp"));
        let file = File::create(&tmp).map_err(|e| DatasetError::io(&tmp, e))?;
        // Images are PNG already: only the small columns gain from compression.
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_max_row_group_row_count(Some(1 << 20))
            .build();
        let writer = ArrowWriter::try_new(file, schema(), Some(props)).map_err(|e| {
            DatasetError::invalid(&tmp, format!("cannot start a Parquet file: {e}"))
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            writer: Some(writer),
            rows: 0,
            tasks: 0,
        })
    }

    pub fn write_task(&mut self, task: &Task) -> Result<(), DatasetError> {
        let w = self.writer.as_mut().expect("open until finish");
        let batch = task_batch(task);
        w.write(&batch).map_err(|e| {
            DatasetError::invalid(
                &self.tmp,
                format!("cannot write task {}: {e}", task.task_id),
            )
        })?;
        w.flush()
            .map_err(|e| DatasetError::invalid(&self.tmp, format!("cannot end row group: {e}")))?;
        self.rows += task.images.len() as u64;
        self.tasks += 1;
        Ok(())
    }

    /// Closes the file and renames it into place.
    pub fn finish(mut self) -> Result<(), DatasetError> {
        let w = self.writer.take().expect("open until finish");
        w.close().map_err(|e| {
            DatasetError::invalid(&self.tmp, format!("cannot finish the Parquet file: {e}"))
        })?;
        std::fs::rename(&self.tmp, &self.path).map_err(|e| DatasetError::io(&self.path, e))
    }
}

impl Drop for ShardWriter {
    fn drop(&mut self) {
        if self.writer.is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Opens a shard and checks its schema.
pub fn open_shard(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>, DatasetError> {
    let file = File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| DatasetError::invalid(path, format!("not a readable Parquet file: {e}")))?;
    let want = schema();
    let got = builder.schema();
    for f in want.fields() {
        match got.field_with_name(f.name()) {
            Ok(g) if g.data_type() == f.data_type() => {}
            Ok(g) => {
                return Err(DatasetError::invalid(
                    path,
                    format!(
                        "column `{}` has type {}, expected {}",
                        f.name(),
                        g.data_type(),
                        f.data_type()
                    ),
                ));
            }
            Err(_) => {
                return Err(DatasetError::invalid(
                    path,
                    format!("has no column `{}` (not a GAS shard)", f.name()),
                ));
            }
        }
    }
    Ok(builder)
}

/// Row and row-group (task) counts of a shard, checking its schema.
pub fn shard_counts(path: &Path) -> Result<(u64, u64), DatasetError> {
    let b = open_shard(path)?;
    let md = b.metadata();
    Ok((
        md.file_metadata().num_rows() as u64,
        md.num_row_groups() as u64,
    ))
}

/// Streams the tasks of a shard, one row group at a time.
pub fn for_each_task(
    path: &Path,
    mut visit: impl FnMut(Task) -> Result<(), DatasetError>,
) -> Result<(), DatasetError> {
    let groups = open_shard(path)?.metadata().num_row_groups();
    for g in 0..groups {
        visit(read_task(path, g)?)?;
    }
    Ok(())
}

/// Reads one task: row group `group` of the shard (images and masks included).
pub fn read_task(path: &Path, group: usize) -> Result<Task, DatasetError> {
    let builder = open_shard(path)?;
    let groups = builder.metadata().num_row_groups();
    if group >= groups {
        return Err(DatasetError::invalid(
            path,
            format!("has {groups} row groups (tasks), no row group {group}"),
        ));
    }
    let reader = builder
        .with_row_groups(vec![group])
        .with_batch_size(1 << 16)
        .build()
        .map_err(|e| DatasetError::invalid(path, format!("row group {group}: {e}")))?;
    let mut task: Option<Task> = None;
    for batch in reader {
        let batch = batch.map_err(|e| {
            DatasetError::invalid(path, format!("row group {group} is corrupt: {e}"))
        })?;
        for im in batch_tasks(&batch, path)? {
            match task.as_mut() {
                Some(t) if t.task_id == im.task_id => t.images.extend(im.images),
                Some(t) => {
                    return Err(DatasetError::invalid(
                        path,
                        format!(
                            "row group {group} mixes tasks `{}` and `{}` (one task per row group)",
                            t.task_id, im.task_id
                        ),
                    ));
                }
                None => task = Some(im),
            }
        }
    }
    task.ok_or_else(|| DatasetError::invalid(path, format!("row group {group} is empty")))
}

/// One task's place in a shard, read without its images (see [`task_index`]).
#[derive(Clone, Debug, PartialEq)]
pub struct TaskEntry {
    pub path: PathBuf,
    /// The row group holding the task.
    pub group: usize,
    pub task_id: String,
    pub split: String,
    pub task_name: String,
    /// Images in the task.
    pub images: usize,
}

/// The tasks of a shard, reading only the `task_id`, `split` and `task_name` columns, so a
/// training run can keep an index and read each task ([`read_task`]) when it is drawn.
pub fn task_index(path: &Path) -> Result<Vec<TaskEntry>, DatasetError> {
    let builder = open_shard(path)?;
    let rows_per_group: Vec<usize> = builder
        .metadata()
        .row_groups()
        .iter()
        .map(|g| g.num_rows() as usize)
        .collect();
    let wanted = ["task_id", "split", "task_name"];
    let projection = parquet::arrow::ProjectionMask::columns(builder.parquet_schema(), wanted);
    // One pass over the three name columns; rows are assigned to row groups by their counts.
    let reader = builder
        .with_projection(projection)
        .with_batch_size(1 << 16)
        .build()
        .map_err(|e| DatasetError::invalid(path, format!("not readable: {e}")))?;
    let mut entries: Vec<Option<TaskEntry>> = vec![None; rows_per_group.len()];
    let (mut group, mut left) = (0usize, rows_per_group.first().copied().unwrap_or(0));
    for batch in reader {
        let b = batch.map_err(|e| {
            DatasetError::invalid(path, format!("row group {group} is corrupt: {e}"))
        })?;
        let task_id = col::<StringArray>(&b, "task_id", path)?;
        let split = col::<StringArray>(&b, "split", path)?;
        let task_name = col::<StringArray>(&b, "task_name", path)?;
        for r in 0..b.num_rows() {
            while left == 0 {
                group += 1;
                left = *rows_per_group.get(group).ok_or_else(|| {
                    DatasetError::invalid(path, "holds more rows than its row groups count")
                })?;
            }
            left -= 1;
            match entries[group].as_mut() {
                Some(e) if e.task_id == task_id.value(r) => e.images += 1,
                Some(e) => {
                    return Err(DatasetError::invalid(
                        path,
                        format!(
                            "row group {group} mixes tasks `{}` and `{}` (one task per row group)",
                            e.task_id,
                            task_id.value(r)
                        ),
                    ));
                }
                None => {
                    entries[group] = Some(TaskEntry {
                        path: path.to_path_buf(),
                        group,
                        task_id: task_id.value(r).to_string(),
                        split: split.value(r).to_string(),
                        task_name: task_name.value(r).to_string(),
                        images: 1,
                    })
                }
            }
        }
    }
    entries
        .into_iter()
        .enumerate()
        .map(|(g, e)| {
            e.ok_or_else(|| DatasetError::invalid(path, format!("row group {g} is empty")))
        })
        .collect()
}

fn col<'a, T: 'static>(b: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a T, DatasetError> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| {
            DatasetError::invalid(
                path,
                format!("column `{name}` is missing or has the wrong type"),
            )
        })
}

fn batch_tasks(b: &RecordBatch, path: &Path) -> Result<Vec<Task>, DatasetError> {
    let task_id = col::<StringArray>(b, "task_id", path)?;
    let split = col::<StringArray>(b, "split", path)?;
    let task_name = col::<StringArray>(b, "task_name", path)?;
    let scene = col::<UInt32Array>(b, "scene", path)?;
    let frame = col::<UInt32Array>(b, "frame", path)?;
    let object = col::<UInt32Array>(b, "object", path)?;
    let camera = col::<StringArray>(b, "camera", path)?;
    let width = col::<UInt32Array>(b, "width", path)?;
    let height = col::<UInt32Array>(b, "height", path)?;
    let k = col::<FixedSizeListArray>(b, "intrinsics", path)?;
    let pose = col::<FixedSizeListArray>(b, "camera_pose", path)?;
    let image = col::<BinaryArray>(b, "image", path)?;
    let mask = col::<BinaryArray>(b, "mask", path)?;
    let area = col::<UInt32Array>(b, "mask_area", path)?;
    let kv = k
        .values()
        .as_any()
        .downcast_ref::<Float64Array>()
        .ok_or_else(|| DatasetError::invalid(path, "intrinsics are not float64"))?;
    let pv = pose
        .values()
        .as_any()
        .downcast_ref::<Float64Array>()
        .ok_or_else(|| DatasetError::invalid(path, "camera_pose is not float64"))?;
    let mut out: Vec<Task> = Vec::new();
    for r in 0..b.num_rows() {
        let im = TaskImage {
            scene: scene.value(r),
            frame: frame.value(r),
            object: object.value(r),
            camera: camera.value(r).to_string(),
            width: width.value(r),
            height: height.value(r),
            intrinsics: std::array::from_fn(|i| kv.value(r * 9 + i)),
            camera_pose: std::array::from_fn(|i| pv.value(r * 16 + i)),
            image_png: image.value(r).to_vec(),
            mask_png: mask.value(r).to_vec(),
            mask_area: area.value(r),
        };
        let id = task_id.value(r);
        if out.last().is_none_or(|t| t.task_id != id) {
            out.push(Task {
                task_id: id.to_string(),
                split: split.value(r).to_string(),
                task_name: task_name.value(r).to_string(),
                images: Vec::new(),
            });
        }
        out.last_mut().expect("pushed").images.push(im);
    }
    Ok(out)
}

/// One shard in the manifest.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ShardEntry {
    pub name: String,
    pub split: String,
    pub rows: u64,
    pub tasks: u64,
    pub sha256: String,
}

/// `manifest.json` of a shard directory.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// `gasflow-gas-shards/1`.
    pub format: String,
    /// What made the shards (the builder's settings as JSON).
    pub source: serde_json::Value,
    pub shards: Vec<ShardEntry>,
}

impl Manifest {
    /// A digest of the shards of `split` as the manifest lists them (names, rows, tasks,
    /// sha256), in its order: two shard directories with the same digest hold the same tasks
    /// in the same order.
    pub fn split_digest(&self, split: &str) -> String {
        let mut h = Sha256::new();
        for s in self.shards.iter().filter(|s| s.split == split) {
            h.update(format!("{} {} {} {}\n", s.name, s.rows, s.tasks, s.sha256).as_bytes());
        }
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Checks that every shard of `split` in `dir` has the checksum the manifest gives it.
    pub fn verify_split(&self, dir: &Path, split: &str) -> Result<(), DatasetError> {
        for s in self.shards.iter().filter(|s| s.split == split) {
            let path = dir.join(&s.name);
            let found = sha256_file(&path)?;
            if found != s.sha256 {
                return Err(DatasetError::invalid(
                    &path,
                    format!(
                        "sha256 {found} differs from the manifest's {} (a changed or partly copied shard: copy it again)",
                        s.sha256
                    ),
                ));
            }
        }
        Ok(())
    }
}

pub const MANIFEST_FORMAT: &str = "gasflow-gas-shards/1";
pub const MANIFEST_NAME: &str = "manifest.json";

pub fn sha256_file(path: &Path) -> Result<String, DatasetError> {
    let mut f = File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let mut h = Sha256::new();
    std::io::copy(&mut f, &mut h).map_err(|e| DatasetError::io(path, e))?;
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

pub fn write_manifest(dir: &Path, manifest: &Manifest) -> Result<(), DatasetError> {
    let path = dir.join(MANIFEST_NAME);
    let text = serde_json::to_string_pretty(manifest).expect("serialisable");
    crate::synth::write_atomic(&path, |p| {
        std::fs::write(p, &text).map_err(|e| DatasetError::io(p, e))
    })
}

pub fn read_manifest(dir: &Path) -> Result<Manifest, DatasetError> {
    let path = dir.join(MANIFEST_NAME);
    let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
    let m: Manifest = serde_json::from_str(&text)
        .map_err(|e| DatasetError::invalid(&path, format!("not a shard manifest: {e}")))?;
    if m.format != MANIFEST_FORMAT {
        return Err(DatasetError::invalid(
            &path,
            format!("format `{}`, expected `{MANIFEST_FORMAT}`", m.format),
        ));
    }
    Ok(m)
}

/// Encodes an 8-bit grey image as PNG.
pub fn encode_gray_png(width: u32, height: u32, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut out);
    image::ImageEncoder::write_image(enc, data, width, height, image::ExtendedColorType::L8)
        .expect("in-memory PNG");
    out
}

/// Encodes an 8-bit RGB image as PNG.
pub fn encode_rgb_png(width: u32, height: u32, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut out);
    image::ImageEncoder::write_image(enc, data, width, height, image::ExtendedColorType::Rgb8)
        .expect("in-memory PNG");
    out
}
