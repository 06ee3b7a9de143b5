//! The HTTP server under the page: its own accept loop over hyper (axum's `serve` sets no
//! limits), so that no client can hold the server: a connection that has not sent its request
//! headers within [`HttpLimits::header_read_timeout_s`] is closed (a slow-loris trickling
//! bytes included), a request not answered within [`HttpLimits::request_timeout_s`] gets 503
//! (a body trickled in slowly included), and at most [`HttpLimits::max_connections`] are open
//! at once (more are closed at accept, and logged). Every answer carries the security headers.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use axum::Router;
use axum::extract::Request;
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use serde::{Deserialize, Serialize};
use tokio::sync::{Semaphore, watch};

use super::handlers::ApiError;

/// The server's bounds (teach/web's `http` param).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct HttpLimits {
    /// Open connections at most. Default 256 (a browser opens about 6).
    pub max_connections: usize,
    /// Seconds a connection may take to send a request's headers (also the idle time allowed
    /// between requests on a kept-alive connection). Default 10.
    pub header_read_timeout_s: f64,
    /// Seconds from a request's headers to its answer, reading its body included. Default 30.
    pub request_timeout_s: f64,
}

impl Default for HttpLimits {
    fn default() -> Self {
        Self {
            max_connections: 256,
            header_read_timeout_s: 10.0,
            request_timeout_s: 30.0,
        }
    }
}

impl HttpLimits {
    /// What is wrong with these limits, if anything (a param error names the field).
    pub fn check(&self) -> Result<(), String> {
        if !(1..=65_536).contains(&self.max_connections) {
            return Err(format!(
                "http.max_connections must be from 1 to 65536, not {}",
                self.max_connections
            ));
        }
        for (name, s) in [
            ("header_read_timeout_s", self.header_read_timeout_s),
            ("request_timeout_s", self.request_timeout_s),
        ] {
            if !(s.is_finite() && (0.001..=86_400.0).contains(&s)) {
                return Err(format!(
                    "http.{name} must be a number of seconds from 0.001 to 86400, not {s}"
                ));
            }
        }
        Ok(())
    }
}

/// The headers every answer carries: the page runs only its own script and styles, is never
/// framed, sends no referrer, and nothing is sniffed as another type.
const SECURITY_HEADERS: [(header::HeaderName, &str); 4] = [
    (
        header::CONTENT_SECURITY_POLICY,
        "default-src 'self'; img-src 'self' blob: data:; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'",
    ),
    (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
    (header::X_FRAME_OPTIONS, "DENY"),
    (header::REFERRER_POLICY, "no-referrer"),
];

/// Answers `request` within `limit` (else 503 with a JSON error), with the security headers.
/// API answers are never cached (they carry session state and frames).
async fn bounded(limit: Duration, request: Request, next: Next) -> Response {
    let api = request.uri().path().starts_with("/api/");
    let mut response = match tokio::time::timeout(limit, next.run(request)).await {
        Ok(r) => r,
        Err(_) => ApiError(
            StatusCode::SERVICE_UNAVAILABLE,
            format!(
                "the request was not answered within {:.1} s (http.request_timeout_s): a body sent too slowly, or the server overloaded; try again",
                limit.as_secs_f64()
            ),
        )
        .into_response(),
    };
    let headers = response.headers_mut();
    for (name, value) in SECURITY_HEADERS {
        headers
            .entry(name)
            .or_insert(HeaderValue::from_static(value));
    }
    if api {
        headers
            .entry(header::CACHE_CONTROL)
            .or_insert(HeaderValue::from_static("no-store"));
    }
    response
}

/// `router` with the request timeout and the security headers of `limits`.
pub(super) fn with_limits(router: Router, limits: &HttpLimits) -> Router {
    let limit = Duration::from_secs_f64(limits.request_timeout_s);
    router.layer(axum::middleware::from_fn(
        move |request: Request, next: Next| bounded(limit, request, next),
    ))
}

/// Serves `router` on the connections `listener` hands out until `shutdown` completes; then
/// stops accepting, lets each open connection finish its request, and returns once all closed.
pub(super) async fn serve<L>(
    mut listener: L,
    router: Router,
    limits: HttpLimits,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()>
where
    L: axum::serve::Listener,
    L::Addr: std::fmt::Debug,
{
    let router = with_limits(router, &limits);
    let slots = Arc::new(Semaphore::new(limits.max_connections));
    let refused = Arc::new(AtomicU64::new(0));
    let header_timeout = Duration::from_secs_f64(limits.header_read_timeout_s);
    let (stop, stopped) = watch::channel(());
    tokio::pin!(shutdown);
    loop {
        let (io, peer) = tokio::select! {
            connection = listener.accept() => connection,
            () = &mut shutdown => break,
        };
        let Ok(slot) = slots.clone().try_acquire_owned() else {
            // Logged for the first and then every 100th, so that a flood does not flood the log.
            let n = refused.fetch_add(1, Ordering::Relaxed);
            if n % 100 == 0 {
                tracing::warn!(
                    ?peer,
                    "teach/web: {} connections open (http.max_connections): closed a new one ({} so far)",
                    limits.max_connections,
                    n + 1
                );
            }
            continue;
        };
        let service = TowerToHyperService::new(router.clone());
        let mut stopped = stopped.clone();
        tokio::spawn(async move {
            let _slot = slot;
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder
                .timer(TokioTimer::new())
                .header_read_timeout(header_timeout);
            let connection = builder.serve_connection(TokioIo::new(io), service);
            tokio::pin!(connection);
            tokio::select! {
                result = connection.as_mut() => {
                    if let Err(e) = result {
                        tracing::debug!(?peer, "teach/web: connection ended: {e}");
                    }
                    return;
                }
                _ = stopped.changed() => connection.as_mut().graceful_shutdown(),
            }
            if let Err(e) = connection.await {
                tracing::debug!(?peer, "teach/web: connection ended at shutdown: {e}");
            }
        });
    }
    drop(listener);
    let _ = stop.send(());
    // Every slot back: every connection closed.
    let _ = slots.acquire_many(limits.max_connections as u32).await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_out_of_range_are_named() {
        assert!(HttpLimits::default().check().is_ok());
        for (limits, field) in [
            (
                HttpLimits {
                    max_connections: 0,
                    ..HttpLimits::default()
                },
                "max_connections",
            ),
            (
                HttpLimits {
                    header_read_timeout_s: f64::NAN,
                    ..HttpLimits::default()
                },
                "header_read_timeout_s",
            ),
            (
                HttpLimits {
                    request_timeout_s: 1e30,
                    ..HttpLimits::default()
                },
                "request_timeout_s",
            ),
        ] {
            let e = limits.check().unwrap_err();
            assert!(e.contains(field), "{e}");
        }
    }
}
