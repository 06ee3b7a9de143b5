//! The teaching HTTP API and its page, as a plain library: the caller feeds camera frames with
//! [`TeachServer::set_frame`] and receives accepted demonstrations through a
//! [`DemonstrationSink`]; the Zenoh wiring lives elsewhere.
//!
//! One click session at a time (one teacher per node). Every `/api` route needs
//! `Authorization: Bearer TOKEN` (401 without); bodies are limited in size; clicks are checked
//! against the frame; task names cannot escape a directory.
//!
//! | method and path | body | answer |
//! |---|---|---|
//! | `GET /` , `/app.js`, `/style.css` | | the page (no token: it asks for one) |
//! | `GET /api/state` | | [`SessionState`] |
//! | `GET /api/frame.png` | | the frame being segmented, PNG |
//! | `POST /api/session` | | start over on the latest frame: [`SessionState`] |
//! | `POST /api/click` | `{"x":..,"y":..,"positive":true}` | [`SessionState`] |
//! | `POST /api/undo`, `/api/redo`, `/api/reset` | | [`SessionState`] |
//! | `POST /api/accept` | `{"task":"cup_handle"}` | `{"task":..,"stored":true,"area":..}` once the sink stored it |

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use axum::extract::rejection::JsonRejection;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};

use crate::auth::TokenSet;
use crate::click_segmenter::{Click, SegmenterConfig};
use crate::click_session::ClickSession;
use crate::raster::{Mask, ProbabilityMap, RgbImage};
use crate::task_name::TaskName;

const INDEX_HTML: &str = include_str!("../web/index.html");
const APP_JS: &str = include_str!("../web/app.js");
const STYLE_CSS: &str = include_str!("../web/style.css");

/// Largest accepted request body, bytes: clicks and task names are tiny.
pub const DEFAULT_MAX_BODY_BYTES: usize = 16 * 1024;

/// A mask the teacher accepted for a task.
#[derive(Clone, Debug)]
pub struct Demonstration {
    pub task: TaskName,
    /// Id the frame got from [`TeachServer::set_frame`].
    pub frame_id: u64,
    pub frame: RgbImage,
    pub mask: Mask,
    pub clicks: Vec<Click>,
}

/// Where accepted demonstrations go (the task store). `store` must make the demonstration durable
/// before it returns Ok: the API acknowledges the accept only then.
pub trait DemonstrationSink: Send + Sync + 'static {
    fn store(&self, demonstration: &Demonstration) -> anyhow::Result<()>;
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
    /// Object pixels in the mask.
    pub area: usize,
    /// The mask, row-major, as run lengths alternating background / object, starting with
    /// background (the first run may be 0).
    pub mask_rle: Vec<u32>,
}

struct Session {
    frame_id: u64,
    reviewing: bool,
    frame: RgbImage,
    clicks: ClickSession,
}

struct Inner {
    /// The newest frame, its id and the task model's prediction on it, if any.
    latest: Option<(u64, RgbImage, Option<ProbabilityMap>)>,
    next_id: u64,
    session: Option<Session>,
}

struct Shared {
    tokens: TokenSet,
    sink: Arc<dyn DemonstrationSink>,
    segmenter: SegmenterConfig,
    inner: Mutex<Inner>,
}

/// The teaching server; cheap to clone (shared state).
#[derive(Clone)]
pub struct TeachServer {
    shared: Arc<Shared>,
    max_body_bytes: usize,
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
    pub fn new(tokens: TokenSet, sink: Arc<dyn DemonstrationSink>, segmenter: SegmenterConfig) -> Self {
        let inner = Inner { latest: None, next_id: 1, session: None };
        Self { shared: Arc::new(Shared { tokens, sink, segmenter, inner: Mutex::new(inner) }), max_body_bytes: DEFAULT_MAX_BODY_BYTES }
    }

    pub fn with_max_body_bytes(mut self, bytes: usize) -> Self {
        self.max_body_bytes = bytes;
        self
    }

    /// Offers a new camera frame; returns its id. The current session keeps its frame until
    /// the teacher starts a new one (`POST /api/session`) or none exists yet.
    pub fn set_frame(&self, frame: RgbImage) -> Result<u64, crate::TeachError> {
        self.set_frame_with_prediction(frame, None)
    }

    /// Offers a new frame with the task model's predicted object probability on it (review
    /// mode): a session started on this frame begins with the prediction as its mask and as the
    /// segmenter's prior, so the teacher accepts it as is or fixes it with clicks.
    pub fn set_frame_with_prediction(&self, frame: RgbImage, prediction: Option<ProbabilityMap>) -> Result<u64, crate::TeachError> {
        frame.validate()?;
        if let Some(p) = &prediction {
            if (p.width, p.height) != (frame.width, frame.height) {
                return Err(crate::TeachError::SizeMismatch { width: frame.width, height: frame.height, mask_width: p.width, mask_height: p.height });
            }
            ProbabilityMap::new(p.width, p.height, p.data.clone())?;
        }
        let mut inner = self.shared.inner.lock().unwrap_or_else(|e| e.into_inner());
        let id = inner.next_id;
        inner.next_id += 1;
        inner.latest = Some((id, frame, prediction));
        Ok(id)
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
            .route("/accept", post(accept))
            .route_layer(middleware::from_fn_with_state(self.shared.clone(), require_token));
        Router::new()
            .route("/", get(|| async { ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX_HTML) }))
            .route("/app.js", get(|| async { ([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], APP_JS) }))
            .route("/style.css", get(|| async { ([(header::CONTENT_TYPE, "text/css; charset=utf-8")], STYLE_CSS) }))
            .nest("/api", api)
            .layer(DefaultBodyLimit::max(self.max_body_bytes))
            .with_state(self.shared.clone())
    }

    /// Serves until the listener fails or `shutdown` completes.
    pub async fn serve(self, listener: tokio::net::TcpListener, shutdown: impl std::future::Future<Output = ()> + Send + 'static) -> std::io::Result<()> {
        axum::serve(listener, self.router()).with_graceful_shutdown(shutdown).await
    }

    /// Binds `addr` (e.g. `127.0.0.1:8080`) and serves.
    pub async fn bind_and_serve(self, addr: SocketAddr, shutdown: impl std::future::Future<Output = ()> + Send + 'static) -> std::io::Result<()> {
        let listener = tokio::net::TcpListener::bind(addr).await?;
        self.serve(listener, shutdown).await
    }
}

async fn require_token(State(shared): State<Arc<Shared>>, request: Request, next: Next) -> Response {
    let header = request.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
    if shared.tokens.accepts_header(header) {
        next.run(request).await
    } else {
        let mut r = ApiError(StatusCode::UNAUTHORIZED, "missing or wrong token: send Authorization: Bearer TOKEN".into()).into_response();
        r.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        r
    }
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

fn state_of(inner: &Inner) -> Result<SessionState, ApiError> {
    let s = inner.session.as_ref().ok_or_else(|| ApiError(StatusCode::CONFLICT, "no frame received yet".into()))?;
    let seg = s.clicks.segmentation();
    Ok(SessionState {
        frame_id: s.frame_id,
        reviewing: s.reviewing,
        latest_frame_id: inner.latest.as_ref().map_or(0, |(id, _, _)| *id),
        width: s.frame.width,
        height: s.frame.height,
        clicks: s.clicks.clicks().to_vec(),
        can_undo: !s.clicks.clicks().is_empty(),
        can_redo: s.clicks.can_redo(),
        area: seg.mask.area(),
        mask_rle: run_length(&seg.mask),
    })
}

/// Runs `f` on the locked state off the async threads (segmenting takes tens of milliseconds),
/// first starting a session on the latest frame if there is none (or `restart`).
async fn with_session<T: Send + 'static>(
    shared: Arc<Shared>,
    restart: bool,
    f: impl FnOnce(&mut Inner) -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(move || {
        let mut inner = shared.inner.lock().unwrap_or_else(|e| e.into_inner());
        if restart || inner.session.is_none() {
            let (id, frame, prediction) = inner.latest.clone().ok_or_else(|| ApiError(StatusCode::CONFLICT, "no frame received yet".into()))?;
            let internal = |e: crate::TeachError| ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
            let mut clicks = ClickSession::new(&frame, &shared.segmenter).map_err(internal)?;
            let reviewing = prediction.is_some();
            if reviewing {
                clicks.set_prior(prediction).map_err(internal)?;
            }
            inner.session = Some(Session { frame_id: id, reviewing, frame, clicks });
        }
        f(&mut inner)
    })
    .await
    .map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, format!("segmentation task failed: {e}")))?
}

async fn state(State(shared): State<Arc<Shared>>) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, false, |inner| state_of(inner)).await.map(Json)
}

async fn new_session(State(shared): State<Arc<Shared>>) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, true, |inner| state_of(inner)).await.map(Json)
}

async fn frame_png(State(shared): State<Arc<Shared>>) -> Result<Response, ApiError> {
    let png = with_session(shared, false, |inner| {
        let s = inner.session.as_ref().expect("session started");
        let mut out = Vec::new();
        image::ImageEncoder::write_image(image::codecs::png::PngEncoder::new(&mut out), &s.frame.data, s.frame.width, s.frame.height, image::ExtendedColorType::Rgb8)
            .map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, format!("encoding the frame: {e}")))?;
        Ok(out)
    })
    .await?;
    Ok(([(header::CONTENT_TYPE, "image/png"), (header::CACHE_CONTROL, "no-store")], png).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ClickBody {
    x: u32,
    y: u32,
    positive: bool,
}

async fn click(State(shared): State<Arc<Shared>>, body: Result<Json<ClickBody>, JsonRejection>) -> Result<Json<SessionState>, ApiError> {
    let Json(b) = body?;
    with_session(shared, false, move |inner| {
        let s = inner.session.as_mut().expect("session started");
        s.clicks.add_click(Click { x: b.x, y: b.y, positive: b.positive }).map_err(|e| ApiError(StatusCode::BAD_REQUEST, e.to_string()))?;
        state_of(inner)
    })
    .await
    .map(Json)
}

async fn undo(State(shared): State<Arc<Shared>>) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, false, |inner| {
        inner.session.as_mut().expect("session started").clicks.undo();
        state_of(inner)
    })
    .await
    .map(Json)
}

async fn redo(State(shared): State<Arc<Shared>>) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, false, |inner| {
        inner.session.as_mut().expect("session started").clicks.redo();
        state_of(inner)
    })
    .await
    .map(Json)
}

async fn reset(State(shared): State<Arc<Shared>>) -> Result<Json<SessionState>, ApiError> {
    with_session(shared, false, |inner| {
        inner.session.as_mut().expect("session started").clicks.reset();
        state_of(inner)
    })
    .await
    .map(Json)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AcceptBody {
    task: String,
}

#[derive(Serialize)]
struct Accepted {
    task: TaskName,
    frame_id: u64,
    stored: bool,
    area: usize,
}

async fn accept(State(shared): State<Arc<Shared>>, body: Result<Json<AcceptBody>, JsonRejection>) -> Result<Json<Accepted>, ApiError> {
    let Json(b) = body?;
    let task = TaskName::parse(&b.task).map_err(|e| ApiError(StatusCode::BAD_REQUEST, e.to_string()))?;
    let sink = shared.sink.clone();
    with_session(shared, false, move |inner| {
        let s = inner.session.as_ref().expect("session started");
        let mask = s.clicks.segmentation().mask.clone();
        if mask.area() == 0 {
            return Err(ApiError(StatusCode::BAD_REQUEST, "the mask is empty: click on the object first".into()));
        }
        let demo = Demonstration { task: task.clone(), frame_id: s.frame_id, frame: s.frame.clone(), mask, clicks: s.clicks.clicks().to_vec() };
        sink.store(&demo).map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, format!("storing the demonstration failed: {e:#}")))?;
        Ok(Accepted { task, frame_id: demo.frame_id, stored: true, area: demo.mask.area() })
    })
    .await
    .map(Json)
}
