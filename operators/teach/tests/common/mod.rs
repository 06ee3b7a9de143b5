//! What the HTTP tests share: a server on loopback with an in-memory sink, a frame, and a
//! plain HTTP/1.1 client.
#![allow(dead_code)]

use std::sync::{Arc, Mutex};

use gasflow_teach::web::auth::TokenSet;
use gasflow_teach::web::{Demonstration, DemonstrationSink, TeachServer};
use gasflow_teach::{RgbImage, SegmenterConfig};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

pub const TOKEN: &str = "test-token-0123456789";

#[derive(Default)]
pub struct MemorySink(pub Mutex<Vec<Demonstration>>);

impl DemonstrationSink for MemorySink {
    fn store(&self, d: &Demonstration) -> anyhow::Result<()> {
        self.0.lock().unwrap().push(d.clone());
        Ok(())
    }
}

/// A red square on a grey background, 96 x 64.
pub fn frame() -> RgbImage {
    let (w, h) = (96u32, 64u32);
    let mut data = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let inside = (30..66).contains(&x) && (16..48).contains(&y);
            data.extend_from_slice(if inside {
                &[210, 30, 30]
            } else {
                &[120, 120, 120]
            });
        }
    }
    RgbImage::new(w, h, data).unwrap()
}

pub struct Reply {
    pub status: u16,
    pub headers: String,
    pub body: Vec<u8>,
}

/// One HTTP/1.1 request with `Connection: close`, in the token's default session.
pub async fn request(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<&str>,
) -> Reply {
    request_in(addr, method, path, token, None, body).await
}

/// As [`request`], in the click session `session` (the `X-Gasflow-Session` header).
pub async fn request_in(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    session: Option<&str>,
    body: Option<&str>,
) -> Reply {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n");
    if let Some(t) = token {
        req += &format!("Authorization: Bearer {t}\r\n");
    }
    if let Some(id) = session {
        req += &format!("X-Gasflow-Session: {id}\r\n");
    }
    let body = body.unwrap_or("");
    if !body.is_empty() {
        req += "Content-Type: application/json\r\n";
    }
    req += &format!("Content-Length: {}\r\n\r\n{body}", body.len());
    s.write_all(req.as_bytes()).await.unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).await.unwrap();
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("a header block");
    let headers = String::from_utf8_lossy(&raw[..split]).into_owned();
    let status = headers.split_whitespace().nth(1).unwrap().parse().unwrap();
    Reply {
        status,
        headers,
        body: raw[split + 4..].to_vec(),
    }
}

pub async fn start() -> (
    std::net::SocketAddr,
    TeachServer,
    Arc<MemorySink>,
    tokio::sync::oneshot::Sender<()>,
) {
    start_with(|s| s).await
}

/// As [`start`], the server first set up by `setup`.
pub async fn start_with(
    setup: impl FnOnce(TeachServer) -> TeachServer,
) -> (
    std::net::SocketAddr,
    TeachServer,
    Arc<MemorySink>,
    tokio::sync::oneshot::Sender<()>,
) {
    let sink = Arc::new(MemorySink::default());
    let server = setup(TeachServer::new(
        TokenSet::from_tokens(&[TOKEN]).unwrap(),
        sink.clone(),
        SegmenterConfig::default(),
    ));
    let (addr, stop) = serve_on_loopback(&server).await;
    (addr, server, sink, stop)
}

/// Serves `server` on a free loopback port until the returned sender is sent to or dropped.
pub async fn serve_on_loopback(
    server: &TeachServer,
) -> (std::net::SocketAddr, tokio::sync::oneshot::Sender<()>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let s = server.clone();
    tokio::spawn(async move {
        s.serve(listener, async move {
            let _ = stopped.await;
        })
        .await
        .unwrap()
    });
    (addr, stop)
}
