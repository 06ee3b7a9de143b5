//! Which path goes to which handler, behind which checks: the page's three files, and the
//! `/api` routes behind the bearer token (which also names the client's click session); then
//! serving them over HTTP or HTTPS.

use std::net::SocketAddr;
use std::sync::Arc;

use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{MethodRouter, get, post};

use super::handlers::{self, ApiError, Client, HistoryStep, Start};
use super::session_table::{SESSION_HEADER, SessionKey};
use super::state::{Shared, TeachServer};

const INDEX_HTML: &str = include_str!("../../web/index.html");
const APP_JS: &str = include_str!("../../web/app.js");
const STYLE_CSS: &str = include_str!("../../web/style.css");

impl TeachServer {
    /// The page and the API, as [`TeachServer::serve`] and [`TeachServer::serve_tls`] serve them.
    pub fn router(&self) -> Router {
        // Routes that differ only in how the session starts, or in which step through the click
        // history they take, share a handler; each binds its parameter here.
        let session = |start: Start| {
            move |shared: State<Arc<Shared>>, key: Client| {
                handlers::session_state(start, shared, key)
            }
        };
        let history = |step: HistoryStep| {
            move |shared: State<Arc<Shared>>, key: Client| handlers::history(step, shared, key)
        };
        let api = Router::new()
            .route("/state", get(session(Start::Keep)))
            .route("/frame.png", get(handlers::frame_png))
            .route("/session", post(session(Start::Latest)))
            .route("/click", post(handlers::click))
            .route("/undo", post(history(HistoryStep::Undo)))
            .route("/redo", post(history(HistoryStep::Redo)))
            .route("/reset", post(history(HistoryStep::Reset)))
            .route("/review", post(session(Start::Review)))
            .route("/accept", post(handlers::accept))
            .route(
                "/tasks",
                get(handlers::list_tasks).post(handlers::create_task),
            )
            .route("/tasks/rename", post(handlers::rename_task))
            .route_layer(middleware::from_fn_with_state(
                self.shared.clone(),
                require_token,
            ))
            .fallback(handlers::no_route);
        Router::new()
            .route("/", page_file("text/html; charset=utf-8", INDEX_HTML))
            .route(
                "/app.js",
                page_file("text/javascript; charset=utf-8", APP_JS),
            )
            .route(
                "/style.css",
                page_file("text/css; charset=utf-8", STYLE_CSS),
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
        super::serve::serve(listener, self.router(), self.http, shutdown).await
    }

    /// Serves HTTPS (TLS with `config`, see [`super::tls::server_config`]) until `shutdown`
    /// completes.
    pub async fn serve_tls(
        self,
        listener: tokio::net::TcpListener,
        config: Arc<rustls::ServerConfig>,
        shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        let listener = super::tls::TlsListener::new(listener, config)?;
        super::serve::serve(listener, self.router(), self.http, shutdown).await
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

/// `GET` of one of the page's embedded files.
fn page_file<S: Clone + Send + Sync + 'static>(
    content_type: &'static str,
    body: &'static str,
) -> MethodRouter<S> {
    get(move || async move { ([(header::CONTENT_TYPE, content_type)], body) })
}

/// Lets a request through to `/api` only with a known bearer token, and puts its
/// [`SessionKey`] (the token's hash and the `X-Gasflow-Session` header) on it for the handlers.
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
