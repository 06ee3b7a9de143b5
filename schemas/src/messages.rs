//! The message types of a gasflow dataflow. Each is one row of an Arrow record batch whose
//! schema carries `gasflow.kind` in its metadata; images are row-major, units are in the names.

use std::collections::HashMap;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float32Array, Float64Array, RecordBatch};
use arrow_buffer::{Buffer, ScalarBuffer};
use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::DecodeError;
use crate::columns::{self as col, Row, fixed_list_type, list_type};

/// The kinds of message, as declared by operator ports and checked by `gasflow check`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MessageKind {
    Frame,
    Mask,
    Clicks,
    Demonstration,
    GraspSet,
    ExecutionResult,
    AdaptationStatus,
}

impl MessageKind {
    /// In header-code order: a new kind goes at the end, so older codes keep their meaning.
    pub const ALL: [MessageKind; 7] = [
        Self::Frame,
        Self::Mask,
        Self::Clicks,
        Self::Demonstration,
        Self::GraspSet,
        Self::ExecutionResult,
        Self::AdaptationStatus,
    ];

    /// The name used in schemas, docs and error messages.
    pub fn name(self) -> &'static str {
        match self {
            Self::Frame => "frame",
            Self::Mask => "mask",
            Self::Clicks => "clicks",
            Self::Demonstration => "demonstration",
            Self::GraspSet => "grasp_set",
            Self::ExecutionResult => "execution_result",
            Self::AdaptationStatus => "adaptation_status",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    pub(crate) fn code(self) -> u8 {
        Self::ALL.iter().position(|k| *k == self).expect("listed") as u8 + 1
    }

    pub(crate) fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code).checked_sub(1)?).copied()
    }

    /// The Arrow schema of this kind of message.
    pub fn schema(self) -> SchemaRef {
        match self {
            Self::Frame => Frame::schema(),
            Self::Mask => Mask::schema(),
            Self::Clicks => Clicks::schema(),
            Self::Demonstration => Demonstration::schema(),
            Self::GraspSet => GraspSet::schema(),
            Self::ExecutionResult => ExecutionResult::schema(),
            Self::AdaptationStatus => AdaptationStatus::schema(),
        }
    }
}

impl std::fmt::Display for MessageKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A message type: converts to and from its one-row record batch.
pub trait Message: Sized {
    const KIND: MessageKind;
    fn fields() -> Vec<Field>;
    fn to_columns(&self) -> Vec<ArrayRef>;
    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError>;

    fn schema() -> SchemaRef {
        let metadata = HashMap::from([
            ("gasflow.kind".to_string(), Self::KIND.name().to_string()),
            ("gasflow.schema_version".to_string(), "1".to_string()),
        ]);
        Arc::new(Schema::new_with_metadata(Self::fields(), metadata))
    }

    fn to_batch(&self) -> RecordBatch {
        RecordBatch::try_new(Self::schema(), self.to_columns()).expect("columns match the schema")
    }

    fn from_batch(batch: &RecordBatch) -> Result<Self, DecodeError> {
        let expected = Self::fields();
        let found = batch.schema();
        if found.fields().len() != expected.len()
            || found
                .fields()
                .iter()
                .zip(&expected)
                .any(|(f, e)| f.name() != e.name() || f.data_type() != e.data_type())
        {
            return Err(DecodeError::Schema {
                expected: Self::KIND,
                found: found.to_string(),
            });
        }
        if batch.num_rows() != 1 {
            return Err(DecodeError::Rows(batch.num_rows()));
        }
        Self::from_row(&Row { batch })
    }
}

fn field(name: &str, data_type: DataType) -> Field {
    Field::new(name, data_type, false)
}

fn nullable(name: &str, data_type: DataType) -> Field {
    Field::new(name, data_type, true)
}

fn image_len(width: u32, height: u32, channels: usize) -> Result<usize, DecodeError> {
    (width as usize)
        .checked_mul(height as usize)
        .and_then(|n| n.checked_mul(channels))
        .ok_or_else(|| DecodeError::Field {
            field: "width".into(),
            what: format!("{width}x{height} is too large"),
        })
}

fn check_len(field: &str, found: usize, expected: usize) -> Result<(), DecodeError> {
    if found != expected {
        return Err(DecodeError::Field {
            field: field.to_string(),
            what: format!("holds {found} values, {expected} expected for the image size"),
        });
    }
    Ok(())
}

/// An RGB-D camera frame. Shares its pixel buffers with the decoded message (no copies).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub scene: String,
    /// `kinect`, `realsense`, ...
    pub camera: String,
    /// Frame number within the scene.
    pub index: u32,
    pub width: u32,
    pub height: u32,
    /// RGB8, row-major, `width * height * 3` bytes.
    pub rgb: Buffer,
    /// Depth, row-major, `width * height` values; metres = value / `depth_scale`.
    pub depth: ScalarBuffer<u16>,
    /// Depth units per metre (GraspNet's `factor_depth`: 1000 for millimetres).
    pub depth_scale: f32,
    /// 3x3 pinhole intrinsics, row-major, pixels.
    pub intrinsics: [f64; 9],
    /// 4x4 camera pose in the world (table) frame, row-major, metres.
    pub extrinsics: [f64; 16],
}

impl Message for Frame {
    const KIND: MessageKind = MessageKind::Frame;

    fn fields() -> Vec<Field> {
        vec![
            field("scene", DataType::Utf8),
            field("camera", DataType::Utf8),
            field("index", DataType::UInt32),
            field("width", DataType::UInt32),
            field("height", DataType::UInt32),
            field("rgb", DataType::Binary),
            field("depth", list_type(DataType::UInt16)),
            field("depth_scale", DataType::Float32),
            field("intrinsics", fixed_list_type(DataType::Float64, 9)),
            field("extrinsics", fixed_list_type(DataType::Float64, 16)),
        ]
    }

    fn to_columns(&self) -> Vec<ArrayRef> {
        vec![
            col::utf8(&self.scene),
            col::utf8(&self.camera),
            col::u32(self.index),
            col::u32(self.width),
            col::u32(self.height),
            col::binary(self.rgb.clone()),
            col::u16_list(self.depth.clone()),
            col::f32(self.depth_scale),
            col::f64_fixed(&self.intrinsics),
            col::f64_fixed(&self.extrinsics),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let (width, height) = (row.u32("width")?, row.u32("height")?);
        let rgb = row.binary("rgb")?;
        check_len("rgb", rgb.len(), image_len(width, height, 3)?)?;
        let depth = row.u16_list("depth")?;
        check_len("depth", depth.len(), image_len(width, height, 1)?)?;
        Ok(Self {
            scene: row.utf8("scene")?,
            camera: row.utf8("camera")?,
            index: row.u32("index")?,
            width,
            height,
            rgb,
            depth,
            depth_scale: row.f32("depth_scale")?,
            intrinsics: row.f64_fixed("intrinsics")?,
            extrinsics: row.f64_fixed("extrinsics")?,
        })
    }
}

/// A binary mask over a frame (the grasp area), with an optional per-pixel probability.
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    pub scene: String,
    /// The frame the mask belongs to.
    pub frame_index: u32,
    /// The task the mask was predicted or drawn for, if any.
    pub task: Option<String>,
    pub width: u32,
    pub height: u32,
    /// One byte a pixel, row-major: 0 outside, 255 inside.
    pub mask: Vec<u8>,
    /// Optional probability, one byte a pixel, `p = value / 255`.
    pub probability: Option<Vec<u8>>,
}

impl Message for Mask {
    const KIND: MessageKind = MessageKind::Mask;

    fn fields() -> Vec<Field> {
        vec![
            field("scene", DataType::Utf8),
            field("frame_index", DataType::UInt32),
            nullable("task", DataType::Utf8),
            field("width", DataType::UInt32),
            field("height", DataType::UInt32),
            field("mask", DataType::Binary),
            nullable("probability", DataType::Binary),
        ]
    }

    fn to_columns(&self) -> Vec<ArrayRef> {
        vec![
            col::utf8(&self.scene),
            col::u32(self.frame_index),
            col::opt_utf8(self.task.as_deref()),
            col::u32(self.width),
            col::u32(self.height),
            col::binary(Buffer::from_slice_ref(&self.mask)),
            col::opt_binary(self.probability.as_deref().map(Buffer::from_slice_ref)),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let (width, height) = (row.u32("width")?, row.u32("height")?);
        let n = image_len(width, height, 1)?;
        let mask = row.binary("mask")?.to_vec();
        check_len("mask", mask.len(), n)?;
        let probability = row.opt_binary("probability")?.map(|b| b.to_vec());
        if let Some(p) = &probability {
            check_len("probability", p.len(), n)?;
        }
        Ok(Self {
            scene: row.utf8("scene")?,
            frame_index: row.u32("frame_index")?,
            task: row.opt_utf8("task")?,
            width,
            height,
            mask,
            probability,
        })
    }
}

/// One click on an image: positive (inside the grasp area) or negative.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Click {
    /// Pixel column.
    pub x: u32,
    /// Pixel row.
    pub y: u32,
    pub positive: bool,
}

fn click_columns(clicks: &[Click]) -> [ArrayRef; 3] {
    [
        col::u32_list(clicks.iter().map(|c| c.x).collect()),
        col::u32_list(clicks.iter().map(|c| c.y).collect()),
        col::bool_list(clicks.iter().map(|c| c.positive).collect()),
    ]
}

fn click_fields() -> [Field; 3] {
    [
        field("click_x", list_type(DataType::UInt32)),
        field("click_y", list_type(DataType::UInt32)),
        field("click_positive", list_type(DataType::Boolean)),
    ]
}

fn read_clicks(row: &Row<'_>, width: u32, height: u32) -> Result<Vec<Click>, DecodeError> {
    let (xs, ys, pos) = (
        row.u32_list("click_x")?,
        row.u32_list("click_y")?,
        row.bool_list("click_positive")?,
    );
    if xs.len() != ys.len() || xs.len() != pos.len() {
        return Err(DecodeError::Field {
            field: "click_x".into(),
            what: "click columns differ in length".into(),
        });
    }
    let clicks: Vec<Click> = xs
        .into_iter()
        .zip(ys)
        .zip(pos)
        .map(|((x, y), positive)| Click { x, y, positive })
        .collect();
    if let Some(c) = clicks.iter().find(|c| c.x >= width || c.y >= height) {
        return Err(DecodeError::Field {
            field: "click_x".into(),
            what: format!(
                "click ({}, {}) lies outside the {width}x{height} image",
                c.x, c.y
            ),
        });
    }
    Ok(clicks)
}

/// The clicks a user made on one frame for one task.
#[derive(Clone, Debug, PartialEq)]
pub struct Clicks {
    pub task: String,
    pub scene: String,
    pub frame_index: u32,
    pub width: u32,
    pub height: u32,
    pub clicks: Vec<Click>,
}

impl Message for Clicks {
    const KIND: MessageKind = MessageKind::Clicks;

    fn fields() -> Vec<Field> {
        let mut f = vec![
            field("task", DataType::Utf8),
            field("scene", DataType::Utf8),
            field("frame_index", DataType::UInt32),
            field("width", DataType::UInt32),
            field("height", DataType::UInt32),
        ];
        f.extend(click_fields());
        f
    }

    fn to_columns(&self) -> Vec<ArrayRef> {
        let mut c = vec![
            col::utf8(&self.task),
            col::utf8(&self.scene),
            col::u32(self.frame_index),
            col::u32(self.width),
            col::u32(self.height),
        ];
        c.extend(click_columns(&self.clicks));
        c
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let (width, height) = (row.u32("width")?, row.u32("height")?);
        Ok(Self {
            task: row.utf8("task")?,
            scene: row.utf8("scene")?,
            frame_index: row.u32("frame_index")?,
            width,
            height,
            clicks: read_clicks(row, width, height)?,
        })
    }
}

/// An accepted demonstration: an image and the grasp-area mask a user drew for a task.
#[derive(Clone, Debug, PartialEq)]
pub struct Demonstration {
    pub task: String,
    /// Unique within the task store.
    pub id: String,
    pub scene: String,
    pub frame_index: u32,
    pub width: u32,
    pub height: u32,
    /// RGB8, row-major.
    pub rgb: Vec<u8>,
    /// 0 / 255 per pixel, row-major.
    pub mask: Vec<u8>,
    /// The clicks that produced the mask.
    pub clicks: Vec<Click>,
    /// When it was accepted, ns since the Unix epoch.
    pub accepted_ns: u64,
}

impl Message for Demonstration {
    const KIND: MessageKind = MessageKind::Demonstration;

    fn fields() -> Vec<Field> {
        let mut f = vec![
            field("task", DataType::Utf8),
            field("id", DataType::Utf8),
            field("scene", DataType::Utf8),
            field("frame_index", DataType::UInt32),
            field("width", DataType::UInt32),
            field("height", DataType::UInt32),
            field("rgb", DataType::Binary),
            field("mask", DataType::Binary),
        ];
        f.extend(click_fields());
        f.push(field("accepted_ns", DataType::UInt64));
        f
    }

    fn to_columns(&self) -> Vec<ArrayRef> {
        let mut c = vec![
            col::utf8(&self.task),
            col::utf8(&self.id),
            col::utf8(&self.scene),
            col::u32(self.frame_index),
            col::u32(self.width),
            col::u32(self.height),
            col::binary(Buffer::from_slice_ref(&self.rgb)),
            col::binary(Buffer::from_slice_ref(&self.mask)),
        ];
        c.extend(click_columns(&self.clicks));
        c.push(col::u64(self.accepted_ns));
        c
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let (width, height) = (row.u32("width")?, row.u32("height")?);
        let rgb = row.binary("rgb")?.to_vec();
        check_len("rgb", rgb.len(), image_len(width, height, 3)?)?;
        let mask = row.binary("mask")?.to_vec();
        check_len("mask", mask.len(), image_len(width, height, 1)?)?;
        Ok(Self {
            task: row.utf8("task")?,
            id: row.utf8("id")?,
            scene: row.utf8("scene")?,
            frame_index: row.u32("frame_index")?,
            width,
            height,
            rgb,
            mask,
            clicks: read_clicks(row, width, height)?,
            accepted_ns: row.u64("accepted_ns")?,
        })
    }
}

/// Length of one grasp in graspnetAPI's array convention: score, width, height, depth,
/// rotation (9, row-major), translation (3), object id.
pub const GRASP_ARRAY_LEN: usize = 17;

/// Planned grasps for one frame, best first.
#[derive(Clone, Debug, PartialEq)]
pub struct GraspSet {
    pub scene: String,
    pub frame_index: u32,
    pub task: Option<String>,
    /// In the camera frame, graspnetAPI's 17-float convention (metres).
    pub grasps: Vec<[f32; GRASP_ARRAY_LEN]>,
    /// Per grasp, the Panda TCP pose in the robot base frame, 4x4 row-major, metres.
    pub tcp_in_base: Vec<[f64; 16]>,
    /// Why the set is empty (or was cut short), for a person to read.
    pub reason: Option<String>,
}

impl Message for GraspSet {
    const KIND: MessageKind = MessageKind::GraspSet;

    fn fields() -> Vec<Field> {
        vec![
            field("scene", DataType::Utf8),
            field("frame_index", DataType::UInt32),
            nullable("task", DataType::Utf8),
            field(
                "grasps",
                list_type(fixed_list_type(DataType::Float32, GRASP_ARRAY_LEN as i32)),
            ),
            field(
                "tcp_in_base",
                list_type(fixed_list_type(DataType::Float64, 16)),
            ),
            nullable("reason", DataType::Utf8),
        ]
    }

    fn to_columns(&self) -> Vec<ArrayRef> {
        let grasps: Vec<f32> = self.grasps.iter().flatten().copied().collect();
        let poses: Vec<f64> = self.tcp_in_base.iter().flatten().copied().collect();
        vec![
            col::utf8(&self.scene),
            col::u32(self.frame_index),
            col::opt_utf8(self.task.as_deref()),
            col::fixed_rows(
                DataType::Float32,
                GRASP_ARRAY_LEN as i32,
                Arc::new(Float32Array::from(grasps)),
            ),
            col::fixed_rows(DataType::Float64, 16, Arc::new(Float64Array::from(poses))),
            col::opt_utf8(self.reason.as_deref()),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let grasps = row.fixed_rows::<Float32Array, GRASP_ARRAY_LEN>("grasps")?;
        let tcp_in_base = row.fixed_rows::<Float64Array, 16>("tcp_in_base")?;
        if grasps.len() != tcp_in_base.len() {
            return Err(DecodeError::Field {
                field: "tcp_in_base".into(),
                what: format!("{} poses for {} grasps", tcp_in_base.len(), grasps.len()),
            });
        }
        Ok(Self {
            scene: row.utf8("scene")?,
            frame_index: row.u32("frame_index")?,
            task: row.opt_utf8("task")?,
            grasps,
            tcp_in_base,
            reason: row.opt_utf8("reason")?,
        })
    }
}

/// What happened when a grasp was executed (or refused).
#[derive(Clone, Debug, PartialEq)]
pub struct ExecutionResult {
    pub scene: String,
    pub frame_index: u32,
    /// Rank of the executed grasp in its set, if one was executed.
    pub grasp_rank: Option<u32>,
    pub success: bool,
    /// A short machine-readable outcome: `success`, `collision`, `no_closure`, `refused`, ...
    pub outcome: String,
    /// The details, for a person to read.
    pub detail: String,
}

impl Message for ExecutionResult {
    const KIND: MessageKind = MessageKind::ExecutionResult;

    fn fields() -> Vec<Field> {
        vec![
            field("scene", DataType::Utf8),
            field("frame_index", DataType::UInt32),
            nullable("grasp_rank", DataType::UInt32),
            field("success", DataType::Boolean),
            field("outcome", DataType::Utf8),
            field("detail", DataType::Utf8),
        ]
    }

    fn to_columns(&self) -> Vec<ArrayRef> {
        vec![
            col::utf8(&self.scene),
            col::u32(self.frame_index),
            col::opt_u32(self.grasp_rank),
            col::boolean(self.success),
            col::utf8(&self.outcome),
            col::utf8(&self.detail),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            scene: row.utf8("scene")?,
            frame_index: row.u32("frame_index")?,
            grasp_rank: row.opt_u32("grasp_rank")?,
            success: row.boolean("success")?,
            outcome: row.utf8("outcome")?,
            detail: row.utf8("detail")?,
        })
    }
}

/// Where the few-shot model stands on one task's demonstrations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum AdaptationState {
    /// Adaptation started (on `demonstrations` demonstrations) and has not finished.
    Adapting,
    /// Adapted: predictions for the task now come from the adapted model.
    Adapted,
    /// Adaptation failed; `message` says why.
    Failed,
}

impl AdaptationState {
    pub const ALL: [AdaptationState; 3] = [Self::Adapting, Self::Adapted, Self::Failed];

    /// The value of the `state` column.
    pub fn name(self) -> &'static str {
        match self {
            Self::Adapting => "adapting",
            Self::Adapted => "adapted",
            Self::Failed => "failed",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

impl std::fmt::Display for AdaptationState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The few-shot model's adaptation to a task, as the teaching page shows it in its task picker.
/// Published by the adapting operator when adaptation starts, ends or fails.
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptationStatus {
    pub task: String,
    pub state: AdaptationState,
    /// Demonstrations the adaptation uses.
    pub demonstrations: u32,
    /// Optimisation steps done (so far, while adapting).
    pub steps: u32,
    /// The last training loss, when known.
    pub loss: Option<f32>,
    /// Seconds the adaptation took (so far, while adapting), when known.
    pub seconds: Option<f32>,
    /// The error, for a person to read, when `state` is `failed`.
    pub message: Option<String>,
    /// When this status was determined, ns since the Unix epoch.
    pub updated_ns: u64,
}

impl AdaptationStatus {
    /// Adaptation on `demonstrations` demonstrations has started.
    pub fn adapting(task: impl Into<String>, demonstrations: u32, updated_ns: u64) -> Self {
        Self {
            task: task.into(),
            state: AdaptationState::Adapting,
            demonstrations,
            steps: 0,
            loss: None,
            seconds: None,
            message: None,
            updated_ns,
        }
    }

    /// Adaptation finished after `steps` steps with final `loss`, in `seconds`.
    pub fn adapted(
        task: impl Into<String>,
        demonstrations: u32,
        steps: u32,
        loss: Option<f32>,
        seconds: Option<f32>,
        updated_ns: u64,
    ) -> Self {
        Self {
            task: task.into(),
            state: AdaptationState::Adapted,
            demonstrations,
            steps,
            loss,
            seconds,
            message: None,
            updated_ns,
        }
    }

    /// Adaptation failed with `message` (e.g. the error's `{:#}`).
    pub fn failed(
        task: impl Into<String>,
        demonstrations: u32,
        message: impl Into<String>,
        updated_ns: u64,
    ) -> Self {
        Self {
            task: task.into(),
            state: AdaptationState::Failed,
            demonstrations,
            steps: 0,
            loss: None,
            seconds: None,
            message: Some(message.into()),
            updated_ns,
        }
    }
}

impl Message for AdaptationStatus {
    const KIND: MessageKind = MessageKind::AdaptationStatus;

    fn fields() -> Vec<Field> {
        vec![
            field("task", DataType::Utf8),
            field("state", DataType::Utf8),
            field("demonstrations", DataType::UInt32),
            field("steps", DataType::UInt32),
            nullable("loss", DataType::Float32),
            nullable("seconds", DataType::Float32),
            nullable("message", DataType::Utf8),
            field("updated_ns", DataType::UInt64),
        ]
    }

    fn to_columns(&self) -> Vec<ArrayRef> {
        vec![
            col::utf8(&self.task),
            col::utf8(self.state.name()),
            col::u32(self.demonstrations),
            col::u32(self.steps),
            col::opt_f32(self.loss),
            col::opt_f32(self.seconds),
            col::opt_utf8(self.message.as_deref()),
            col::u64(self.updated_ns),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let state = row.utf8("state")?;
        let state = AdaptationState::from_name(&state).ok_or_else(|| DecodeError::Field {
            field: "state".into(),
            what: format!("`{state}` is not one of adapting, adapted, failed"),
        })?;
        Ok(Self {
            task: row.utf8("task")?,
            state,
            demonstrations: row.u32("demonstrations")?,
            steps: row.u32("steps")?,
            loss: row.opt_f32("loss")?,
            seconds: row.opt_f32("seconds")?,
            message: row.opt_utf8("message")?,
            updated_ns: row.u64("updated_ns")?,
        })
    }
}
