//! The teaching HTTP API and its page, as a plain library: the caller feeds camera frames with
//! [`TeachServer::set_frame`] and receives accepted demonstrations through a
//! [`DemonstrationSink`]; the Zenoh wiring lives elsewhere.
//!
//! One click session per client: the page sends a random id in the `X-Gasflow-Session` header
//! (a client without it gets one session per token), so several teachers click at once without
//! mixing; sessions are bounded in number and expire unused ([`crate::session_table`]). Every
//! `/api` route needs `Authorization: Bearer TOKEN` (401 without); bodies are limited in size;
//! clicks are checked against the frame; task names cannot escape a directory.
//!
//! | method and path | body | answer |
//! |---|---|---|
//! | `GET /` , `/app.js`, `/style.css` | | the page (no token: it asks for one) |
//! | `GET /api/state` | | [`SessionState`] |
//! | `GET /api/frame.png` | | the frame being segmented, PNG |
//! | `POST /api/session` | | start over on the latest frame: [`SessionState`] |
//! | `POST /api/click` | `{"x":..,"y":..,"positive":true}` | [`SessionState`] |
//! | `POST /api/undo`, `/api/redo`, `/api/reset` | | [`SessionState`] |
//! | `POST /api/review` | | start over on the newest frame that has a prediction: [`SessionState`] |
//! | `POST /api/accept` | `{"task":"cup_handle"}` | [`Accepted`] once the sink stored it (and the publisher published it) |
//! | `GET /api/tasks` | | [`TaskList`] |
//! | `POST /api/tasks` | `{"name":"cup_handle"}` | [`TaskList`] (201; 409 if it exists) |
//! | `POST /api/tasks/rename` | `{"from":"cup","to":"cup_handle"}` | [`TaskList`] (404 / 409) |

use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use axum::extract::rejection::JsonRejection;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Extension, Json, Router};
use serde::{Deserialize, Serialize};

use crate::auth::TokenSet;
use crate::click_segmenter::{Click, SegmenterConfig};
use crate::click_session::ClickSession;
use crate::raster::{Mask, ProbabilityMap, RgbImage};
use crate::session_table::{SESSION_HEADER, SessionKey, SessionLimits, SessionTable};
use crate::task_name::TaskName;
use crate::task_store::{StoreError, TaskInfo};

const INDEX_HTML: &str = include_str!("../web/index.html");
const APP_JS: &str = include_str!("../web/app.js");
const STYLE_CSS: &str = include_str!("../web/style.css");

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

impl DemonstrationSink for crate::task_store::TaskStore {
    fn store(&self, demonstration: &Demonstration) -> anyhow::Result<()> {
        self.write(&demonstration.to_message())?;
        Ok(())
    }

    fn tasks(&self) -> Result<Vec<TaskInfo>, StoreError> {
        crate::task_store::TaskStore::tasks(self)
    }

    fn create_task(&self, task: &TaskName) -> Result<(), StoreError> {
        crate::task_store::TaskStore::create_task(self, task)
    }

    fn rename_task(&self, from: &TaskName, to: &TaskName) -> Result<(), StoreError> {
        crate::task_store::TaskStore::rename_task(self, from, to)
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

/// A task as the picker shows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskSummary {
    pub name: String,
    pub demonstrations: usize,
    pub adaptation: AdaptationStatus,
}

/// `GET /api/tasks`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskList {
    pub tasks: Vec<TaskSummary>,
}

/// The answer to an accept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Accepted {
    pub task: String,
    pub id: String,
    pub frame_id: u64,
    pub stored: bool,
    /// Published on the dataflow (false when the server has no publisher).
    pub published: bool,
    pub area: usize,
}

/// What the page needs to draw the current session.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SessionState {
    pub frame_id: u64,
    /// The session started from the task model's prediction (review mode).
    pub reviewing: bool,
    /// Id of the newest frame received (newer than `frame_id` when the camera moved on).
    pub latest_frame_id: u64,
    pub width: u32,
    pub height: u32,
    pub clicks: Vec<Click>,
    pub can_undo: bool,
    pub can_redo: bool,
    /// The task the session's prediction was made for (review mode).
    #[serde(default)]
    pub prediction_task: Option<String>,
    /// Id of the newest frame that has a prediction (`POST /api/review` starts on it).
    #[serde(default)]
    pub review_frame_id: Option<u64>,
    /// Object pixels in the mask.
    pub area: usize,
    /// The mask, row-major, as run lengths alternating background / object, starting with
    /// background (the first run may be 0).
    pub mask_rle: Vec<u32>,
}

struct Session {
    frame_id: u64,
    reviewing: bool,
    prediction_task: Option<String>,
    origin: FrameOrigin,
    frame: Arc<RgbImage>,
    clicks: ClickSession,
}

/// A received frame with the task model's prediction on it, if any.
#[derive(Clone)]
struct Slot {
    id: u64,
    origin: FrameOrigin,
    frame: Arc<RgbImage>,
    prediction: Option<Arc<ProbabilityMap>>,
    prediction_task: Option<String>,
}

struct Inner {
    /// The newest frame.
    latest: Option<Slot>,
    /// The last [`RECENT_FRAMES`] frames, newest last, for predictions to find their frame.
    recent: VecDeque<Slot>,
    /// The newest frame that has a prediction.
    review: Option<Slot>,
    next_id: u64,
    /// The teachers' click sessions; each has its own lock.
    sessions: SessionTable<Session>,
    adaptation: HashMap<String, AdaptationStatus>,
}

struct Shared {
    tokens: TokenSet,
    sink: Arc<dyn DemonstrationSink>,
    publisher: Option<tokio::sync::mpsc::Sender<PublishRequest>>,
    segmenter: SegmenterConfig,
    inner: Mutex<Inner>,
}

/// The teaching server; cheap to clone (shared state).
#[derive(Clone)]
pub struct TeachServer {
    shared: Arc<Shared>,
    max_body_bytes: usize,
}

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

#[derive(Debug)]
struct ApiError(StatusCode, String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(serde_json::json!({ "error": self.1 }))).into_response()
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> Self {
        ApiError(r.status(), r.body_text())
    }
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
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.shared.inner.lock().unwrap_or_else(|e| e.into_inner())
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
    ) -> Result<bool, crate::task_name::BadTaskName> {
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
    pub fn set_frame(&self, frame: RgbImage) -> Result<u64, crate::TeachError> {
        self.set_frame_with_prediction(frame, None)
    }

    /// Offers a new frame with the task model's predicted object probability on it (review
    /// mode): a session started on this frame begins with the prediction as its mask and as the
    /// segmenter's prior, so the teacher accepts it as is or fixes it with clicks.
    pub fn set_frame_with_prediction(
        &self,
        frame: RgbImage,
        prediction: Option<ProbabilityMap>,
    ) -> Result<u64, crate::TeachError> {
        if let Some(p) = &prediction {
            check_prediction(&frame, p)?;
        }
        self.add_frame(frame, FrameOrigin::default(), prediction)
    }

    /// Offers a camera frame of the dataflow, remembering where it came from (a prediction
    /// names its frame by origin, and a demonstration carries it).
    pub fn set_frame_from(
        &self,
        frame: RgbImage,
        origin: FrameOrigin,
    ) -> Result<u64, crate::TeachError> {
        self.add_frame(frame, origin, None)
    }

    fn add_frame(
        &self,
        frame: RgbImage,
        origin: FrameOrigin,
        prediction: Option<ProbabilityMap>,
    ) -> Result<u64, crate::TeachError> {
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
    ) -> Result<Option<u64>, crate::TeachError> {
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

    pub fn router(&self) -> Router {
        let api = Router::new()
            .route("/state", get(state))
            .route("/frame.png", get(frame_png))
            .route("/session", post(new_session))
            .route("/click", post(click))
            .route("/undo", post(undo))
            .route("/redo", post(redo))
            .route("/reset", post(reset))
            .route("/review", post(review_session))
            .route("/accept", post(accept))
            .route("/tasks", get(list_tasks).post(create_task))
            .route("/tasks/rename", post(rename_task))
            .route_layer(middleware::from_fn_with_state(
                self.shared.clone(),
                require_token,
            ));
        Router::new()
            .route(
                "/",
                get(|| async {
                    (
                        [(header::CONTENT_TYPE, "text/html; charset=utf-8")],
                        INDEX_HTML,
                    )
                }),
            )
            .route(
                "/app.js",
                get(|| async {
                    (
                        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
                        APP_JS,
                    )
                }),
            )
            .route(
                "/style.css",
                get(|| async {
                    (
                        [(header::CONTENT_TYPE, "text/css; charset=utf-8")],
                        STYLE_CSS,
                    )
                }),
            )
            .nest("/api", api)
            .layer(DefaultBodyLimit::max(self.max_body_bytes))
            .with_state(self.shared.clone())
    }

    /// Serves plain HTTP until the listener fails or `shutdown` completes.
    pub async fn serve(
        self,
        listener: tokio::net::TcpListener,
        shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        axum::serve(listener, self.router())
            .with_graceful_shutdown(shutdown)
            .await
    }

    /// Serves HTTPS (TLS with `config`, see [`crate::tls::server_config`]) until `shutdown`
    /// completes.
    pub async fn serve_tls(
        self,
        listener: tokio::net::TcpListener,
        config: Arc<rustls::ServerConfig>,
        shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        let listener = crate::tls::TlsListener::new(listener, config)?;
        axum::serve(listener, self.router())
            .with_graceful_shutdown(shutdown)
            .await
    }

    /// Binds `addr` (e.g. `127.0.0.1:8080`) and serves.
    pub async fn bind_and_serve(
        self,
        addr: SocketAddr,
        shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        let listener = tokio::net::TcpListener::bind(addr).await?;
        self.serve(listener, shutdown).await
    }
}

async fn require_token(
    State(shared): State<Arc<Shared>>,
    mut request: Request,
    next: Next,
) -> Response {
    let header = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok());
    if shared.tokens.accepts_header(header) {
        let token = header
            .and_then(|v| v.strip_prefix("Bearer "))
            .unwrap_or("")
            .trim()
            .to_string();
        let id = match request.headers().get(SESSION_HEADER).map(|v| v.to_str()) {
            None => None,
            Some(Ok(id)) => Some(id.to_string()),
            Some(Err(_)) => {
                return ApiError(
                    StatusCode::BAD_REQUEST,
                    format!("the {SESSION_HEADER} header is not text"),
                )
                .into_response();
            }
        };
        match SessionKey::new(&token, id.as_deref()) {
            Ok(key) => {
                request.extensions_mut().insert(key);
                next.run(request).await
            }
            Err(e) => ApiError(StatusCode::BAD_REQUEST, e.to_string()).into_response(),
        }
    } else {
        let mut r = ApiError(
            StatusCode::UNAUTHORIZED,
            "missing or wrong token: send Authorization: Bearer TOKEN".into(),
        )
        .into_response();
        r.headers_mut()
            .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        r
    }
}

fn check_prediction(frame: &RgbImage, p: &ProbabilityMap) -> Result<(), crate::TeachError> {
    if (p.width, p.height) != (frame.width, frame.height) {
        return Err(crate::TeachError::SizeMismatch {
            width: frame.width,
            height: frame.height,
            mask_width: p.width,
            mask_height: p.height,
        });
    }
    ProbabilityMap::new(p.width, p.height, p.data.clone())?;
    Ok(())
}

fn run_length(mask: &Mask) -> Vec<u32> {
    let mut runs = Vec::new();
    let mut current = false;
    let mut count = 0u32;
    for &v in &mask.data {
        let on = v != 0;
        if on != current {
            runs.push(count);
            count = 0;
            current = on;
        }
        count += 1;
    }
    runs.push(count);
    runs
}

/// What a request saw of the frames when it looked up its session.
struct Frames {
    latest: Option<Slot>,
    review: Option<Slot>,
}

fn state_of(s: &Session, frames: &Frames) -> SessionState {
    let seg = s.clicks.segmentation();
    SessionState {
        frame_id: s.frame_id,
        reviewing: s.reviewing,
        latest_frame_id: frames.latest.as_ref().map_or(0, |l| l.id),
        prediction_task: s.prediction_task.clone(),
        review_frame_id: frames.review.as_ref().map(|r| r.id),
        width: s.frame.width,
        height: s.frame.height,
        clicks: s.clicks.clicks().to_vec(),
        can_undo: !s.clicks.clicks().is_empty(),
        can_redo: s.clicks.can_redo(),
        area: seg.mask.area(),
        mask_rle: run_length(&seg.mask),
    }
}

/// Which frame a session starts on.
#[derive(Clone, Copy, PartialEq)]
enum Start {
    /// Keep the current session; start one on the newest frame if there is none.
    Keep,
    /// Start over on the newest frame.
    Latest,
    /// Start over on the newest frame that has a prediction (review mode).
    Review,
}

/// Runs `f` on the client's session off the async threads (segmenting takes tens of
/// milliseconds), first starting it as `start` says. The server-wide lock is held only to find
/// the session and the newest frames; the work runs under the session's own lock, so other
/// teachers and incoming frames do not wait for it.
async fn with_session<T: Send + 'static>(
    shared: Arc<Shared>,
    key: SessionKey,
    start: Start,
    f: impl FnOnce(&mut Session, &Frames) -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(move || {
        let (cell, frames) = {
            let mut inner = shared.inner.lock().unwrap_or_else(|e| e.into_inner());
            let cell = inner
                .sessions
                .get_or_create(&key, std::time::Instant::now())
                .map_err(|full| ApiError(StatusCode::SERVICE_UNAVAILABLE, full.to_string()))?;
            let frames = Frames {
                latest: inner.latest.clone(),
                review: inner.review.clone(),
            };
            (cell, frames)
        };
        let mut session = cell.lock().unwrap_or_else(|e| e.into_inner());
        if start != Start::Keep || session.is_none() {
            let slot = match start {
                Start::Review => frames.review.clone().ok_or_else(|| {
                    ApiError(
                        StatusCode::CONFLICT,
                        "no prediction received yet: nothing to review".into(),
                    )
                })?,
                _ => frames.latest.clone().ok_or_else(|| {
                    ApiError(StatusCode::CONFLICT, "no frame received yet".into())
                })?,
            };
            let internal =
                |e: crate::TeachError| ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
            let mut clicks = ClickSession::new(&slot.frame, &shared.segmenter).map_err(internal)?;
            let reviewing = slot.prediction.is_some();
            if let Some(prediction) = &slot.prediction {
                clicks
                    .set_prior(Some(ProbabilityMap::clone(prediction)))
                    .map_err(internal)?;
            }
            *session = Some(Session {
                frame_id: slot.id,
                reviewing,
                prediction_task: slot.prediction_task,
                origin: slot.origin,
                frame: slot.frame,
                clicks,
            });
        }
        f(session.as_mut().expect("started above"), &frames)
    })
    .await
    .map_err(|e| {
        ApiError(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("segmentation task failed: {e}"),
        )
    })?
}

type Client = Extension<SessionKey>;

async fn state(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, key, Start::Keep, |s, f| Ok(state_of(s, f)))
        .await
        .map(Json)
}

async fn new_session(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, key, Start::Latest, |s, f| Ok(state_of(s, f)))
        .await
        .map(Json)
}

async fn review_session(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, key, Start::Review, |s, f| Ok(state_of(s, f)))
        .await
        .map(Json)
}

async fn frame_png(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
) -> Result<Response, ApiError> {
    let png = with_session(shared, key, Start::Keep, |s, _| {
        let mut out = Vec::new();
        image::ImageEncoder::write_image(
            image::codecs::png::PngEncoder::new(&mut out),
            &s.frame.data,
            s.frame.width,
            s.frame.height,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| {
            ApiError(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("encoding the frame: {e}"),
            )
        })?;
        Ok(out)
    })
    .await?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        png,
    )
        .into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ClickBody {
    x: u32,
    y: u32,
    positive: bool,
}

async fn click(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
    body: Result<Json<ClickBody>, JsonRejection>,
) -> Result<Json<SessionState>, ApiError> {
    let Json(b) = body?;
    with_session(shared, key, Start::Keep, move |s, frames| {
        s.clicks
            .add_click(Click {
                x: b.x,
                y: b.y,
                positive: b.positive,
            })
            .map_err(|e| ApiError(StatusCode::BAD_REQUEST, e.to_string()))?;
        Ok(state_of(s, frames))
    })
    .await
    .map(Json)
}

async fn undo(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, key, Start::Keep, |s, frames| {
        s.clicks.undo();
        Ok(state_of(s, frames))
    })
    .await
    .map(Json)
}

async fn redo(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, key, Start::Keep, |s, frames| {
        s.clicks.redo();
        Ok(state_of(s, frames))
    })
    .await
    .map(Json)
}

async fn reset(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, key, Start::Keep, |s, frames| {
        s.clicks.reset();
        Ok(state_of(s, frames))
    })
    .await
    .map(Json)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AcceptBody {
    task: String,
}

/// Stores (durably, through the sink), then publishes, then acknowledges. The session lock is
/// not held while storing or publishing, so frames keep arriving meanwhile.
async fn accept(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
    body: Result<Json<AcceptBody>, JsonRejection>,
) -> Result<Json<Accepted>, ApiError> {
    let Json(b) = body?;
    let task =
        TaskName::parse(&b.task).map_err(|e| ApiError(StatusCode::BAD_REQUEST, e.to_string()))?;
    let demo = with_session(shared.clone(), key, Start::Keep, move |s, _| {
        let mask = s.clicks.segmentation().mask.clone();
        if mask.area() == 0 {
            return Err(ApiError(
                StatusCode::BAD_REQUEST,
                "the mask is empty: click on the object first".into(),
            ));
        }
        let accepted_ns = now_ns();
        Ok(Demonstration {
            id: format!("{accepted_ns}-{}", s.frame_id),
            task,
            frame_id: s.frame_id,
            origin: s.origin.clone(),
            frame: RgbImage::clone(&s.frame),
            mask,
            clicks: s.clicks.clicks().to_vec(),
            accepted_ns,
        })
    })
    .await?;
    let sink = shared.sink.clone();
    let demo = tokio::task::spawn_blocking(move || sink.store(&demo).map(|()| demo))
        .await
        .map_err(|e| {
            ApiError(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("storing task failed: {e}"),
            )
        })?
        .map_err(|e| {
            ApiError(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("storing the demonstration failed: {e:#}"),
            )
        })?;
    let published = match &shared.publisher {
        None => false,
        Some(publisher) => {
            let not_published = |why: String| {
                ApiError(
                    StatusCode::BAD_GATEWAY,
                    format!(
                        "stored as {}/{} but not published: {why}",
                        demo.task, demo.id
                    ),
                )
            };
            let (done, answer) = tokio::sync::oneshot::channel();
            publisher
                .send(PublishRequest {
                    demonstration: demo.to_message(),
                    done,
                })
                .await
                .map_err(|_| not_published("the dataflow output is closed".into()))?;
            answer
                .await
                .map_err(|_| not_published("the dataflow output is closed".into()))?
                .map_err(not_published)?;
            true
        }
    };
    Ok(Json(Accepted {
        task: demo.task.to_string(),
        id: demo.id,
        frame_id: demo.frame_id,
        stored: true,
        published,
        area: demo.mask.area(),
    }))
}

fn store_error(e: StoreError) -> ApiError {
    let status = match &e {
        StoreError::BadName(_) => StatusCode::BAD_REQUEST,
        StoreError::NoSuchTask(_) | StoreError::NoSuchDemonstration { .. } => StatusCode::NOT_FOUND,
        StoreError::TaskExists(_) | StoreError::DemonstrationExists { .. } => StatusCode::CONFLICT,
        StoreError::Unsupported => StatusCode::NOT_IMPLEMENTED,
        StoreError::Io { .. } | StoreError::Corrupt { .. } => StatusCode::INTERNAL_SERVER_ERROR,
    };
    ApiError(status, e.to_string())
}

/// Runs a task-store operation off the async threads, then lists the tasks.
async fn with_tasks(
    shared: Arc<Shared>,
    f: impl FnOnce(&dyn DemonstrationSink) -> Result<(), StoreError> + Send + 'static,
) -> Result<Json<TaskList>, ApiError> {
    let s = shared.clone();
    let tasks =
        tokio::task::spawn_blocking(move || f(s.sink.as_ref()).and_then(|()| s.sink.tasks()))
            .await
            .map_err(|e| {
                ApiError(
                    StatusCode::INTERNAL_SERVER_ERROR,
                    format!("task store failed: {e}"),
                )
            })?
            .map_err(store_error)?;
    let inner = shared.inner.lock().unwrap_or_else(|e| e.into_inner());
    let tasks = tasks
        .into_iter()
        .map(|t| TaskSummary {
            adaptation: inner.adaptation.get(&t.name).cloned().unwrap_or_default(),
            name: t.name,
            demonstrations: t.demonstrations,
        })
        .collect();
    Ok(Json(TaskList { tasks }))
}

fn task_name(name: &str) -> Result<TaskName, ApiError> {
    TaskName::parse(name).map_err(|e| ApiError(StatusCode::BAD_REQUEST, e.to_string()))
}

async fn list_tasks(State(shared): State<Arc<Shared>>) -> Result<Json<TaskList>, ApiError> {
    with_tasks(shared, |_| Ok(())).await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CreateTaskBody {
    name: String,
}

async fn create_task(
    State(shared): State<Arc<Shared>>,
    body: Result<Json<CreateTaskBody>, JsonRejection>,
) -> Result<(StatusCode, Json<TaskList>), ApiError> {
    let Json(b) = body?;
    let task = task_name(&b.name)?;
    with_tasks(shared, move |sink| sink.create_task(&task))
        .await
        .map(|list| (StatusCode::CREATED, list))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RenameTaskBody {
    from: String,
    to: String,
}

async fn rename_task(
    State(shared): State<Arc<Shared>>,
    body: Result<Json<RenameTaskBody>, JsonRejection>,
) -> Result<Json<TaskList>, ApiError> {
    let Json(b) = body?;
    let (from, to) = (task_name(&b.from)?, task_name(&b.to)?);
    let sink = shared.sink.clone();
    let (f, t) = (from.clone(), to.clone());
    tokio::task::spawn_blocking(move || sink.rename_task(&f, &t))
        .await
        .map_err(|e| {
            ApiError(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("task store failed: {e}"),
            )
        })?
        .map_err(store_error)?;
    {
        let mut inner = shared.inner.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(status) = inner.adaptation.remove(from.as_str()) {
            inner.adaptation.insert(to.to_string(), status);
        }
    }
    with_tasks(shared, |_| Ok(())).await
}
