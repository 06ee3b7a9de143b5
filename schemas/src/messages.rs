//! The message types of a gasflow dataflow. Each is one row of an Arrow record batch whose
//! schema carries `gasflow.kind` in its metadata; images are row-major, units are in the names.

use std::collections::HashMap;
use std::sync::Arc;

use arrow_array::{ArrayRef, RecordBatch, StringArray};
use arrow_buffer::{Buffer, ScalarBuffer};
use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::DecodeError;
use crate::columns::{self as col, Column, MessageColumn, Row, column, computed};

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
    MetaWeights,
    MetaTask,
    MetaTaskResult,
    TrainProgress,
}

impl MessageKind {
    /// In header-code order: a new kind goes at the end, so older codes keep their meaning.
    pub const ALL: [MessageKind; 11] = [
        Self::Frame,
        Self::Mask,
        Self::Clicks,
        Self::Demonstration,
        Self::GraspSet,
        Self::ExecutionResult,
        Self::AdaptationStatus,
        Self::MetaWeights,
        Self::MetaTask,
        Self::MetaTaskResult,
        Self::TrainProgress,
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
            Self::MetaWeights => "meta_weights",
            Self::MetaTask => "meta_task",
            Self::MetaTaskResult => "meta_task_result",
            Self::TrainProgress => "train_progress",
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
            Self::MetaWeights => crate::MetaWeights::schema(),
            Self::MetaTask => crate::MetaTask::schema(),
            Self::MetaTaskResult => crate::MetaTaskResult::schema(),
            Self::TrainProgress => crate::TrainProgress::schema(),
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
    /// The columns, in schema order, each with the part of the message it holds.
    fn columns() -> Vec<MessageColumn<Self>>;
    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError>;

    fn fields() -> Vec<Field> {
        Self::columns().into_iter().map(|c| c.field).collect()
    }

    fn schema() -> SchemaRef {
        let metadata = HashMap::from([
            ("gasflow.kind".to_string(), Self::KIND.name().to_string()),
            ("gasflow.schema_version".to_string(), "1".to_string()),
        ]);
        Arc::new(Schema::new_with_metadata(Self::fields(), metadata))
    }

    fn to_batch(&self) -> RecordBatch {
        let arrays = Self::columns().iter().map(|c| c.to_array(self)).collect();
        RecordBatch::try_new(Self::schema(), arrays).expect("columns match the schema")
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

/// The `width` and `height` columns, pixels.
fn image_size(row: &Row<'_>) -> Result<(u32, u32), DecodeError> {
    Ok((row.get("width")?, row.get("height")?))
}

fn image_len(width: u32, height: u32, channels: usize) -> Result<usize, DecodeError> {
    (width as usize)
        .checked_mul(height as usize)
        .and_then(|n| n.checked_mul(channels))
        .ok_or_else(|| DecodeError::field("width", format!("{width}x{height} is too large")))
}

fn check_len(field: &str, found: usize, expected: usize) -> Result<(), DecodeError> {
    if found != expected {
        return Err(DecodeError::field(
            field,
            format!("holds {found} values, {expected} expected for the image size"),
        ));
    }
    Ok(())
}

/// Checks that image column `field` holds `found` values, `channels` a pixel.
fn check_image_len(
    field: &str,
    found: usize,
    width: u32,
    height: u32,
    channels: usize,
) -> Result<(), DecodeError> {
    check_len(field, found, image_len(width, height, channels)?)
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

    fn columns() -> Vec<MessageColumn<Self>> {
        vec![
            column("scene", |m| &m.scene),
            column("camera", |m| &m.camera),
            column("index", |m| &m.index),
            column("width", |m| &m.width),
            column("height", |m| &m.height),
            column("rgb", |m| &m.rgb),
            column("depth", |m| &m.depth),
            column("depth_scale", |m| &m.depth_scale),
            column("intrinsics", |m| &m.intrinsics),
            column("extrinsics", |m| &m.extrinsics),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let (width, height) = image_size(row)?;
        let rgb: Buffer = row.get("rgb")?;
        check_image_len("rgb", rgb.len(), width, height, 3)?;
        let depth: ScalarBuffer<u16> = row.get("depth")?;
        check_image_len("depth", depth.len(), width, height, 1)?;
        Ok(Self {
            scene: row.get("scene")?,
            camera: row.get("camera")?,
            index: row.get("index")?,
            width,
            height,
            rgb,
            depth,
            depth_scale: row.get("depth_scale")?,
            intrinsics: row.get("intrinsics")?,
            extrinsics: row.get("extrinsics")?,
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

    fn columns() -> Vec<MessageColumn<Self>> {
        vec![
            column("scene", |m| &m.scene),
            column("frame_index", |m| &m.frame_index),
            column("task", |m| &m.task),
            column("width", |m| &m.width),
            column("height", |m| &m.height),
            column("mask", |m| &m.mask),
            column("probability", |m| &m.probability),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let (width, height) = image_size(row)?;
        let n = image_len(width, height, 1)?;
        let mask: Vec<u8> = row.get("mask")?;
        check_len("mask", mask.len(), n)?;
        let probability: Option<Vec<u8>> = row.get("probability")?;
        if let Some(p) = &probability {
            check_len("probability", p.len(), n)?;
        }
        Ok(Self {
            scene: row.get("scene")?,
            frame_index: row.get("frame_index")?,
            task: row.get("task")?,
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

/// The three click columns of a message whose clicks `clicks` picks.
fn click_columns<M: 'static>(clicks: fn(&M) -> &[Click]) -> [MessageColumn<M>; 3] {
    [
        computed("click_x", move |m| {
            clicks(m).iter().map(|c| c.x).collect::<Vec<u32>>()
        }),
        computed("click_y", move |m| {
            clicks(m).iter().map(|c| c.y).collect::<Vec<u32>>()
        }),
        computed("click_positive", move |m| {
            clicks(m).iter().map(|c| c.positive).collect::<Vec<bool>>()
        }),
    ]
}

fn read_clicks(row: &Row<'_>, width: u32, height: u32) -> Result<Vec<Click>, DecodeError> {
    let (xs, ys, pos): (Vec<u32>, Vec<u32>, Vec<bool>) = (
        row.get("click_x")?,
        row.get("click_y")?,
        row.get("click_positive")?,
    );
    if xs.len() != ys.len() || xs.len() != pos.len() {
        return Err(DecodeError::field(
            "click_x",
            "click columns differ in length",
        ));
    }
    let clicks: Vec<Click> = xs
        .into_iter()
        .zip(ys)
        .zip(pos)
        .map(|((x, y), positive)| Click { x, y, positive })
        .collect();
    if let Some(c) = clicks.iter().find(|c| c.x >= width || c.y >= height) {
        return Err(DecodeError::field(
            "click_x",
            format!(
                "click ({}, {}) lies outside the {width}x{height} image",
                c.x, c.y
            ),
        ));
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

    fn columns() -> Vec<MessageColumn<Self>> {
        let [click_x, click_y, click_positive] = click_columns(|m: &Self| &m.clicks);
        vec![
            column("task", |m| &m.task),
            column("scene", |m| &m.scene),
            column("frame_index", |m| &m.frame_index),
            column("width", |m| &m.width),
            column("height", |m| &m.height),
            click_x,
            click_y,
            click_positive,
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let (width, height) = image_size(row)?;
        Ok(Self {
            task: row.get("task")?,
            scene: row.get("scene")?,
            frame_index: row.get("frame_index")?,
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

    fn columns() -> Vec<MessageColumn<Self>> {
        let [click_x, click_y, click_positive] = click_columns(|m: &Self| &m.clicks);
        vec![
            column("task", |m| &m.task),
            column("id", |m| &m.id),
            column("scene", |m| &m.scene),
            column("frame_index", |m| &m.frame_index),
            column("width", |m| &m.width),
            column("height", |m| &m.height),
            column("rgb", |m| &m.rgb),
            column("mask", |m| &m.mask),
            click_x,
            click_y,
            click_positive,
            column("accepted_ns", |m| &m.accepted_ns),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let (width, height) = image_size(row)?;
        let rgb: Vec<u8> = row.get("rgb")?;
        check_image_len("rgb", rgb.len(), width, height, 3)?;
        let mask: Vec<u8> = row.get("mask")?;
        check_image_len("mask", mask.len(), width, height, 1)?;
        Ok(Self {
            task: row.get("task")?,
            id: row.get("id")?,
            scene: row.get("scene")?,
            frame_index: row.get("frame_index")?,
            width,
            height,
            rgb,
            mask,
            clicks: read_clicks(row, width, height)?,
            accepted_ns: row.get("accepted_ns")?,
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

    fn columns() -> Vec<MessageColumn<Self>> {
        vec![
            column("scene", |m| &m.scene),
            column("frame_index", |m| &m.frame_index),
            column("task", |m| &m.task),
            column("grasps", |m| &m.grasps),
            column("tcp_in_base", |m| &m.tcp_in_base),
            column("reason", |m| &m.reason),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let grasps: Vec<[f32; GRASP_ARRAY_LEN]> = row.get("grasps")?;
        let tcp_in_base: Vec<[f64; 16]> = row.get("tcp_in_base")?;
        if grasps.len() != tcp_in_base.len() {
            return Err(DecodeError::field(
                "tcp_in_base",
                format!("{} poses for {} grasps", tcp_in_base.len(), grasps.len()),
            ));
        }
        Ok(Self {
            scene: row.get("scene")?,
            frame_index: row.get("frame_index")?,
            task: row.get("task")?,
            grasps,
            tcp_in_base,
            reason: row.get("reason")?,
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

    fn columns() -> Vec<MessageColumn<Self>> {
        vec![
            column("scene", |m| &m.scene),
            column("frame_index", |m| &m.frame_index),
            column("grasp_rank", |m| &m.grasp_rank),
            column("success", |m| &m.success),
            column("outcome", |m| &m.outcome),
            column("detail", |m| &m.detail),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            scene: row.get("scene")?,
            frame_index: row.get("frame_index")?,
            grasp_rank: row.get("grasp_rank")?,
            success: row.get("success")?,
            outcome: row.get("outcome")?,
            detail: row.get("detail")?,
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

/// The `state` column: the state's name.
impl Column for AdaptationState {
    type Array = StringArray;

    fn data_type() -> DataType {
        DataType::Utf8
    }

    fn to_array(&self) -> ArrayRef {
        col::utf8(self.name())
    }

    fn from_array(array: &StringArray, name: &str) -> Result<Self, DecodeError> {
        let state = array.value(0);
        Self::from_name(state).ok_or_else(|| {
            DecodeError::field(
                name,
                format!("`{state}` is not one of adapting, adapted, failed"),
            )
        })
    }
}

impl Message for AdaptationStatus {
    const KIND: MessageKind = MessageKind::AdaptationStatus;

    fn columns() -> Vec<MessageColumn<Self>> {
        vec![
            column("task", |m| &m.task),
            column("state", |m| &m.state),
            column("demonstrations", |m| &m.demonstrations),
            column("steps", |m| &m.steps),
            column("loss", |m| &m.loss),
            column("seconds", |m| &m.seconds),
            column("message", |m| &m.message),
            column("updated_ns", |m| &m.updated_ns),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        let state = row.get("state")?;
        Ok(Self {
            task: row.get("task")?,
            state,
            demonstrations: row.get("demonstrations")?,
            steps: row.get("steps")?,
            loss: row.get("loss")?,
            seconds: row.get("seconds")?,
            message: row.get("message")?,
            updated_ns: row.get("updated_ns")?,
        })
    }
}
