//! The request handlers of `/api`: each finds the client's click session (or the task store)
//! off the async threads, does one thing, and answers JSON ([`SessionState`], [`Accepted`],
//! [`TaskList`]) or an error with its status code.

use std::sync::Arc;

use axum::extract::rejection::JsonRejection;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::{Deserialize, Serialize};

use super::session_table::SessionKey;
use super::state::{AdaptationStatus, Demonstration, DemonstrationSink, PublishRequest};
use super::state::{Session, Shared, Slot};
use super::task_name::TaskName;
use super::task_store::StoreError;
use crate::TeachError;
use crate::segmenter::click_segmenter::Click;
use crate::segmenter::click_session::ClickSession;
use crate::segmenter::raster::{Mask, ProbabilityMap, RgbImage};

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

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// An error answer: the status code and a message, sent as `{"error": MESSAGE}`.
#[derive(Debug)]
pub(super) struct ApiError(pub(super) StatusCode, pub(super) String);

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

/// The mask as [`SessionState::mask_rle`] carries it.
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
pub(super) enum Start {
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
            let mut inner = shared.lock();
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
                |e: TeachError| ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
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

/// The client's session key, which `require_token` put on the request.
pub(super) type Client = Extension<SessionKey>;

/// The client's session state, after starting the session as `start` says: `GET /api/state`
/// keeps it, `POST /api/session` and `POST /api/review` start over.
pub(super) async fn session_state(
    start: Start,
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
) -> Result<Json<SessionState>, ApiError> {
    state_after(shared, key, start, |_| Ok(())).await
}

/// Runs `f` on the client's clicks (the session started as `start` says) and answers the
/// session's state after it.
async fn state_after(
    shared: Arc<Shared>,
    key: SessionKey,
    start: Start,
    f: impl FnOnce(&mut ClickSession) -> Result<(), ApiError> + Send + 'static,
) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, key, start, move |s, frames| {
        f(&mut s.clicks)?;
        Ok(state_of(s, frames))
    })
    .await
    .map(Json)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FrameQuery {
    id: Option<u64>,
}

/// `GET /api/frame.png[?id=N]`: the session's frame; with `id`, only if it is that frame.
pub(super) async fn frame_png(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
    query: Result<Query<FrameQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let wanted = query
        .map_err(|r| ApiError(StatusCode::BAD_REQUEST, r.body_text()))?
        .0
        .id;
    let png = with_session(shared, key, Start::Keep, move |s, _| {
        if let Some(id) = wanted.filter(|&id| id != s.frame_id) {
            return Err(ApiError(
                StatusCode::NOT_FOUND,
                format!(
                    "frame {id} is not this session's frame (it segments frame {}); POST /api/session starts on the latest",
                    s.frame_id
                ),
            ));
        }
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
pub(super) struct ClickBody {
    x: u32,
    y: u32,
    positive: bool,
}

/// Any other `/api` path: 404 with a JSON error that names it (`uri` is relative to `/api`).
pub(super) async fn no_route(method: axum::http::Method, uri: axum::http::Uri) -> ApiError {
    ApiError(
        StatusCode::NOT_FOUND,
        format!(
            "there is no {method} /api{}: the API's routes are /api/state, frame.png, session, click, undo, redo, reset, review, accept, tasks and tasks/rename",
            uri.path()
        ),
    )
}

pub(super) async fn click(
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
    body: Result<Json<ClickBody>, JsonRejection>,
) -> Result<Json<SessionState>, ApiError> {
    let Json(b) = body?;
    state_after(shared, key, Start::Keep, move |clicks| {
        let click = Click {
            x: b.x,
            y: b.y,
            positive: b.positive,
        };
        clicks
            .add_click(click)
            .map(|_| ())
            .map_err(|e| ApiError(StatusCode::BAD_REQUEST, e.to_string()))
    })
    .await
}

/// A step through the session's click history: `POST /api/undo`, `/api/redo`, `/api/reset`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum HistoryStep {
    Undo,
    Redo,
    Reset,
}

impl HistoryStep {
    fn apply(self, clicks: &mut ClickSession) {
        match self {
            Self::Undo => {
                clicks.undo();
            }
            Self::Redo => {
                clicks.redo();
            }
            Self::Reset => clicks.reset(),
        }
    }
}

/// Takes `step` on the client's session and answers its state (also when there was nothing to
/// undo or redo).
pub(super) async fn history(
    step: HistoryStep,
    State(shared): State<Arc<Shared>>,
    Extension(key): Client,
) -> Result<Json<SessionState>, ApiError> {
    state_after(shared, key, Start::Keep, move |clicks| {
        step.apply(clicks);
        Ok(())
    })
    .await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct AcceptBody {
    task: String,
}

/// Stores (durably, through the sink), then publishes, then acknowledges. The session lock is
/// not held while storing or publishing, so frames keep arriving meanwhile.
pub(super) async fn accept(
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
    let inner = shared.lock();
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

pub(super) async fn list_tasks(
    State(shared): State<Arc<Shared>>,
) -> Result<Json<TaskList>, ApiError> {
    with_tasks(shared, |_| Ok(())).await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct CreateTaskBody {
    name: String,
}

pub(super) async fn create_task(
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
pub(super) struct RenameTaskBody {
    from: String,
    to: String,
}

pub(super) async fn rename_task(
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
        let mut inner = shared.lock();
        if let Some(status) = inner.adaptation.remove(from.as_str()) {
            inner.adaptation.insert(to.to_string(), status);
        }
    }
    with_tasks(shared, |_| Ok(())).await
}
