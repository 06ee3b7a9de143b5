//! The teaching server's state: the frames it was offered (with the task model's predictions),
//! the teachers' click sessions, the adaptation status per task, and where accepted
//! demonstrations go ([`DemonstrationSink`], [`PublishRequest`]). The caller feeds it through
//! [`TeachServer`]'s methods; the HTTP side is in `routes.rs` and `handlers.rs`.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};

use serde::{Deserialize, Serialize};

use super::auth::TokenSet;
use super::session_table::{SessionLimits, SessionTable};
use super::task_name::{BadTaskName, TaskName};
use super::task_store::{StoreError, TaskInfo, TaskStore};
use crate::TeachError;
use crate::segmenter::click_segmenter::{Click, SegmenterConfig};
use crate::segmenter::click_session::ClickSession;
use crate::segmenter::raster::{Mask, ProbabilityMap, RgbImage};

/// Largest accepted request body, bytes: clicks and task names are tiny.
pub const DEFAULT_MAX_BODY_BYTES: usize = 16 * 1024;

/// Tasks whose adaptation status is remembered: a bound on what the dataflow can make us hold.
pub const MAX_ADAPTATION_TASKS: usize = 4096;

/// Frames remembered for matching predictions that arrive after their frame.
pub const RECENT_FRAMES: usize = 16;

/// Where a frame came from in the dataflow: the camera's scene and frame index.
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct FrameOrigin {
    pub scene: String,
    pub frame_index: u32,
}

/// A mask the teacher accepted for a task.
#[derive(Clone, Debug)]
pub struct Demonstration {
    pub task: TaskName,
    /// Unique id: the acceptance time (ns since the Unix epoch) and the frame id.
    pub id: String,
    /// Id the frame got from [`TeachServer::set_frame`].
    pub frame_id: u64,
    pub origin: FrameOrigin,
    pub frame: RgbImage,
    pub mask: Mask,
    pub clicks: Vec<Click>,
    /// When it was accepted, ns since the Unix epoch.
    pub accepted_ns: u64,
}

impl Demonstration {
    /// The dataflow's `demonstration` message.
    pub fn to_message(&self) -> gasflow_schemas::Demonstration {
        gasflow_schemas::Demonstration {
            task: self.task.to_string(),
            id: self.id.clone(),
            scene: self.origin.scene.clone(),
            frame_index: self.origin.frame_index,
            width: self.frame.width,
            height: self.frame.height,
            rgb: self.frame.data.clone(),
            mask: self
                .mask
                .data
                .iter()
                .map(|&v| if v != 0 { 255 } else { 0 })
                .collect(),
            clicks: self.clicks.iter().map(|&c| c.into()).collect(),
            accepted_ns: self.accepted_ns,
        }
    }
}

/// Where accepted demonstrations go (the task store). `store` must make the demonstration durable
/// before it returns Ok: the API acknowledges the accept only then. The task methods back the
/// page's task picker; a sink without a task list keeps the defaults (501 on those routes).
pub trait DemonstrationSink: Send + Sync + 'static {
    fn store(&self, demonstration: &Demonstration) -> anyhow::Result<()>;

    /// Every task with its number of demonstrations.
    fn tasks(&self) -> Result<Vec<TaskInfo>, StoreError> {
        Err(StoreError::Unsupported)
    }

    fn create_task(&self, _task: &TaskName) -> Result<(), StoreError> {
        Err(StoreError::Unsupported)
    }

    fn rename_task(&self, _from: &TaskName, _to: &TaskName) -> Result<(), StoreError> {
        Err(StoreError::Unsupported)
    }
}

impl DemonstrationSink for TaskStore {
    fn store(&self, demonstration: &Demonstration) -> anyhow::Result<()> {
        self.write(&demonstration.to_message())?;
        Ok(())
    }

    fn tasks(&self) -> Result<Vec<TaskInfo>, StoreError> {
        TaskStore::tasks(self)
    }

    fn create_task(&self, task: &TaskName) -> Result<(), StoreError> {
        TaskStore::create_task(self, task)
    }

    fn rename_task(&self, from: &TaskName, to: &TaskName) -> Result<(), StoreError> {
        TaskStore::rename_task(self, from, to)
    }
}

/// A stored demonstration to publish on the dataflow; the accept is acknowledged once `done`
/// answers Ok (the sequence number), or answered 502 with the error.
#[derive(Debug)]
pub struct PublishRequest {
    pub demonstration: gasflow_schemas::Demonstration,
    pub done: tokio::sync::oneshot::Sender<Result<u64, String>>,
}

/// How far the task model is adapted to a task, as the picker shows it. Filled from the
/// dataflow's `adaptation_status` messages ([`TeachServer::set_adaptation_status`]); a task no
/// message named yet is honestly `not_adapted`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum AdaptationStatus {
    #[default]
    NotAdapted,
    /// Adapting on this many demonstrations; `steps` and `seconds` so far.
    Adapting {
        demonstrations: u32,
        steps: u32,
        #[serde(default)]
        seconds: Option<f32>,
        updated_ns: u64,
    },
    /// Adapted to this many demonstrations.
    Adapted {
        demonstrations: u32,
        steps: u32,
        #[serde(default)]
        loss: Option<f32>,
        #[serde(default)]
        seconds: Option<f32>,
        updated_ns: u64,
    },
    Failed {
        demonstrations: u32,
        reason: String,
        updated_ns: u64,
    },
}

impl AdaptationStatus {
    /// When the status was determined (ns since the Unix epoch); 0 for `not_adapted`.
    pub fn updated_ns(&self) -> u64 {
        match self {
            Self::NotAdapted => 0,
            Self::Adapting { updated_ns, .. }
            | Self::Adapted { updated_ns, .. }
            | Self::Failed { updated_ns, .. } => *updated_ns,
        }
    }
}

impl From<&gasflow_schemas::AdaptationStatus> for AdaptationStatus {
    fn from(m: &gasflow_schemas::AdaptationStatus) -> Self {
        use gasflow_schemas::AdaptationState as S;
        // Non-finite numbers have no JSON form: they are dropped rather than failing the list.
        let finite = |v: Option<f32>| v.filter(|v| v.is_finite());
        match m.state {
            S::Adapting => Self::Adapting {
                demonstrations: m.demonstrations,
                steps: m.steps,
                seconds: finite(m.seconds),
                updated_ns: m.updated_ns,
            },
            S::Adapted => Self::Adapted {
                demonstrations: m.demonstrations,
                steps: m.steps,
                loss: finite(m.loss),
                seconds: finite(m.seconds),
                updated_ns: m.updated_ns,
            },
            S::Failed => Self::Failed {
                demonstrations: m.demonstrations,
                reason: m
                    .message
                    .clone()
                    .unwrap_or_else(|| "no reason given".into()),
                updated_ns: m.updated_ns,
            },
        }
    }
}

/// One teacher's click session on one frame.
pub(super) struct Session {
    pub(super) frame_id: u64,
    pub(super) reviewing: bool,
    pub(super) prediction_task: Option<String>,
    pub(super) origin: FrameOrigin,
    pub(super) frame: Arc<RgbImage>,
    pub(super) clicks: ClickSession,
}

/// A received frame with the task model's prediction on it, if any.
#[derive(Clone)]
pub(super) struct Slot {
    pub(super) id: u64,
    pub(super) origin: FrameOrigin,
    pub(super) frame: Arc<RgbImage>,
    pub(super) prediction: Option<Arc<ProbabilityMap>>,
    pub(super) prediction_task: Option<String>,
}

/// What the server-wide lock guards.
pub(super) struct Inner {
    /// The newest frame.
    pub(super) latest: Option<Slot>,
    /// The last [`RECENT_FRAMES`] frames, newest last, for predictions to find their frame.
    recent: VecDeque<Slot>,
    /// The newest frame that has a prediction.
    pub(super) review: Option<Slot>,
    next_id: u64,
    /// The teachers' click sessions; each has its own lock.
    pub(super) sessions: SessionTable<Session>,
    pub(super) adaptation: HashMap<String, AdaptationStatus>,
}

/// What every clone of the server and every request shares.
pub(super) struct Shared {
    pub(super) tokens: TokenSet,
    pub(super) sink: Arc<dyn DemonstrationSink>,
    pub(super) publisher: Option<tokio::sync::mpsc::Sender<PublishRequest>>,
    pub(super) segmenter: SegmenterConfig,
    inner: Mutex<Inner>,
}

impl Shared {
    /// The server-wide lock; a panic elsewhere does not make the state unusable.
    pub(super) fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The teaching server; cheap to clone (shared state).
#[derive(Clone)]
pub struct TeachServer {
    pub(super) shared: Arc<Shared>,
    pub(super) max_body_bytes: usize,
    pub(super) http: super::serve::HttpLimits,
}

impl TeachServer {
    pub fn new(
        tokens: TokenSet,
        sink: Arc<dyn DemonstrationSink>,
        segmenter: SegmenterConfig,
    ) -> Self {
        Self::build(tokens, sink, None, segmenter)
    }

    /// A server that, after the sink stored an accepted demonstration, hands it to `publisher`
    /// (the operator publishes it on the dataflow) and acknowledges the accept only once that
    /// answered.
    pub fn with_publisher(
        tokens: TokenSet,
        sink: Arc<dyn DemonstrationSink>,
        publisher: tokio::sync::mpsc::Sender<PublishRequest>,
        segmenter: SegmenterConfig,
    ) -> Self {
        Self::build(tokens, sink, Some(publisher), segmenter)
    }

    fn build(
        tokens: TokenSet,
        sink: Arc<dyn DemonstrationSink>,
        publisher: Option<tokio::sync::mpsc::Sender<PublishRequest>>,
        segmenter: SegmenterConfig,
    ) -> Self {
        let inner = Inner {
            latest: None,
            recent: VecDeque::new(),
            review: None,
            next_id: 1,
            sessions: SessionTable::new(SessionLimits::default()),
            adaptation: HashMap::new(),
        };
        let shared = Shared {
            tokens,
            sink,
            publisher,
            segmenter,
            inner: Mutex::new(inner),
        };
        Self {
            shared: Arc::new(shared),
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            http: super::serve::HttpLimits::default(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.shared.lock()
    }

    /// Records the task model's adaptation status for a task (shown in the task picker).
    pub fn set_adaptation(&self, task: &TaskName, status: AdaptationStatus) {
        self.lock().adaptation.insert(task.to_string(), status);
    }

    /// Records an `adaptation_status` message of the dataflow. A message older than the one
    /// already held for its task (by `updated_ns`) is ignored, so a late `adapting` cannot
    /// hide the `adapted` that followed it; returns whether it was recorded. At most
    /// [`MAX_ADAPTATION_TASKS`] tasks are remembered (the oldest status goes first).
    pub fn set_adaptation_status(
        &self,
        message: &gasflow_schemas::AdaptationStatus,
    ) -> Result<bool, BadTaskName> {
        let task = TaskName::parse(&message.task)?;
        let status = AdaptationStatus::from(message);
        let mut inner = self.lock();
        if let Some(held) = inner.adaptation.get(task.as_str()) {
            if held.updated_ns() > status.updated_ns() {
                return Ok(false);
            }
        } else if inner.adaptation.len() >= MAX_ADAPTATION_TASKS {
            let oldest = inner
                .adaptation
                .iter()
                .min_by_key(|(_, s)| s.updated_ns())
                .map(|(name, _)| name.clone());
            if let Some(oldest) = oldest {
                inner.adaptation.remove(&oldest);
            }
        }
        inner.adaptation.insert(task.to_string(), status);
        Ok(true)
    }

    /// Connection and time bounds of the HTTP server ([`super::serve`]).
    pub fn with_http_limits(mut self, limits: super::serve::HttpLimits) -> Self {
        self.http = limits;
        self
    }

    pub fn with_max_body_bytes(mut self, bytes: usize) -> Self {
        self.max_body_bytes = bytes;
        self
    }

    /// How many click sessions may be open at once and when an unused one is dropped
    /// (default [`SessionLimits::default`]). Drops the current sessions.
    pub fn with_session_limits(self, limits: SessionLimits) -> Self {
        self.lock().sessions = SessionTable::new(limits);
        self
    }

    /// Click sessions open now (expired ones not yet dropped included).
    pub fn session_count(&self) -> usize {
        self.lock().sessions.len()
    }

    /// Offers a new camera frame; returns its id. The current session keeps its frame until
    /// the teacher starts a new one (`POST /api/session`) or none exists yet.
    pub fn set_frame(&self, frame: RgbImage) -> Result<u64, TeachError> {
        self.set_frame_with_prediction(frame, None)
    }

    /// Offers a new frame with the task model's predicted object probability on it (review
    /// mode): a session started on this frame begins with the prediction as its mask and as the
    /// segmenter's prior, so the teacher accepts it as is or fixes it with clicks.
    pub fn set_frame_with_prediction(
        &self,
        frame: RgbImage,
        prediction: Option<ProbabilityMap>,
    ) -> Result<u64, TeachError> {
        if let Some(p) = &prediction {
            check_prediction(&frame, p)?;
        }
        self.add_frame(frame, FrameOrigin::default(), prediction)
    }

    /// Offers a camera frame of the dataflow, remembering where it came from (a prediction
    /// names its frame by origin, and a demonstration carries it).
    pub fn set_frame_from(&self, frame: RgbImage, origin: FrameOrigin) -> Result<u64, TeachError> {
        self.add_frame(frame, origin, None)
    }

    fn add_frame(
        &self,
        frame: RgbImage,
        origin: FrameOrigin,
        prediction: Option<ProbabilityMap>,
    ) -> Result<u64, TeachError> {
        frame.validate()?;
        let mut inner = self.lock();
        let id = inner.next_id;
        inner.next_id += 1;
        let slot = Slot {
            id,
            origin,
            frame: Arc::new(frame),
            prediction: prediction.map(Arc::new),
            prediction_task: None,
        };
        if slot.prediction.is_some() {
            inner.review = Some(slot.clone());
        }
        inner.recent.push_back(slot.clone());
        while inner.recent.len() > RECENT_FRAMES {
            inner.recent.pop_front();
        }
        inner.latest = Some(slot);
        Ok(id)
    }

    /// Attaches the task model's prediction to the newest recent frame with this origin, which
    /// becomes the frame of review mode (`POST /api/review`). Returns the frame's id, or None
    /// when no recent frame matches (the prediction came too late).
    pub fn offer_prediction(
        &self,
        origin: &FrameOrigin,
        task: Option<String>,
        prediction: ProbabilityMap,
    ) -> Result<Option<u64>, TeachError> {
        let mut inner = self.lock();
        let Some(slot) = inner.recent.iter_mut().rev().find(|s| &s.origin == origin) else {
            return Ok(None);
        };
        check_prediction(&slot.frame, &prediction)?;
        slot.prediction = Some(Arc::new(prediction));
        slot.prediction_task = task;
        let slot = slot.clone();
        let newer = inner.review.as_ref().is_none_or(|r| r.id <= slot.id);
        if newer {
            inner.review = Some(slot.clone());
        }
        Ok(Some(slot.id))
    }
}

/// A prediction must have the frame's size and hold probabilities.
fn check_prediction(frame: &RgbImage, p: &ProbabilityMap) -> Result<(), TeachError> {
    if (p.width, p.height) != (frame.width, frame.height) {
        return Err(TeachError::SizeMismatch {
            width: frame.width,
            height: frame.height,
            mask_width: p.width,
            mask_height: p.height,
        });
    }
    ProbabilityMap::new(p.width, p.height, p.data.clone())?;
    Ok(())
}
