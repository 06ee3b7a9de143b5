//! The teaching API over real HTTP on loopback.

use std::sync::{Arc, Mutex};

use gasflow_teach::auth::TokenSet;
use gasflow_teach::web_api::{Demonstration, DemonstrationSink, SessionState, TeachServer};
use gasflow_teach::{ProbabilityMap, RgbImage, SegmenterConfig};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

const TOKEN: &str = "test-token-0123456789";

#[derive(Default)]
struct MemorySink(Mutex<Vec<Demonstration>>);

impl DemonstrationSink for MemorySink {
    fn store(&self, d: &Demonstration) -> anyhow::Result<()> {
        self.0.lock().unwrap().push(d.clone());
        Ok(())
    }
}

/// A red square on a grey background, 96 x 64.
fn frame() -> RgbImage {
    let (w, h) = (96u32, 64u32);
    let mut data = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let inside = (30..66).contains(&x) && (16..48).contains(&y);
            data.extend_from_slice(if inside { &[210, 30, 30] } else { &[120, 120, 120] });
        }
    }
    RgbImage::new(w, h, data).unwrap()
}

struct Reply {
    status: u16,
    headers: String,
    body: Vec<u8>,
}

/// One HTTP/1.1 request with `Connection: close`.
async fn request(addr: std::net::SocketAddr, method: &str, path: &str, token: Option<&str>, body: Option<&str>) -> Reply {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n");
    if let Some(t) = token {
        req += &format!("Authorization: Bearer {t}\r\n");
    }
    let body = body.unwrap_or("");
    if !body.is_empty() {
        req += "Content-Type: application/json\r\n";
    }
    req += &format!("Content-Length: {}\r\n\r\n{body}", body.len());
    s.write_all(req.as_bytes()).await.unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).await.unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("a header block");
    let headers = String::from_utf8_lossy(&raw[..split]).into_owned();
    let status = headers.split_whitespace().nth(1).unwrap().parse().unwrap();
    Reply { status, headers, body: raw[split + 4..].to_vec() }
}

async fn start() -> (std::net::SocketAddr, TeachServer, Arc<MemorySink>, tokio::sync::oneshot::Sender<()>) {
    let sink = Arc::new(MemorySink::default());
    let server = TeachServer::new(TokenSet::from_tokens(&[TOKEN]).unwrap(), sink.clone(), SegmenterConfig::default());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let s = server.clone();
    tokio::spawn(async move { s.serve(listener, async move { let _ = stopped.await; }).await.unwrap() });
    (addr, server, sink, stop)
}

fn state(r: &Reply) -> SessionState {
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    serde_json::from_slice(&r.body).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clicks_undo_and_accept_over_http() {
    let (addr, server, sink, stop) = start().await;
    // Before any frame: a clear conflict, not a hang or a panic.
    assert_eq!(request(addr, "GET", "/api/state", Some(TOKEN), None).await.status, 409);
    server.set_frame(frame()).unwrap();

    let page = request(addr, "GET", "/", None, None).await;
    assert_eq!(page.status, 200);
    assert!(String::from_utf8_lossy(&page.body).contains("app.js"));

    let png = request(addr, "GET", "/api/frame.png", Some(TOKEN), None).await;
    assert_eq!(png.status, 200);
    assert!(png.body.starts_with(b"\x89PNG"));

    let s = state(&request(addr, "POST", "/api/click", Some(TOKEN), Some(r#"{"x":48,"y":32,"positive":true}"#)).await);
    assert_eq!((s.width, s.height, s.clicks.len()), (96, 64, 1));
    // The square is 36 x 32 = 1152 pixels.
    assert!((1000..1300).contains(&s.area), "area {}", s.area);
    assert_eq!(s.mask_rle.iter().map(|&r| r as usize).sum::<usize>(), 96 * 64);

    let s2 = state(&request(addr, "POST", "/api/click", Some(TOKEN), Some(r#"{"x":5,"y":5,"positive":false}"#)).await);
    assert_eq!(s2.clicks.len(), 2);
    let back = state(&request(addr, "POST", "/api/undo", Some(TOKEN), None).await);
    assert_eq!(back.mask_rle, s.mask_rle);
    assert!(back.can_redo);
    let again = state(&request(addr, "POST", "/api/redo", Some(TOKEN), None).await);
    assert_eq!(again.clicks.len(), 2);

    let ok = request(addr, "POST", "/api/accept", Some(TOKEN), Some(r#"{"task":"cup_handle"}"#)).await;
    assert_eq!(ok.status, 200, "{}", String::from_utf8_lossy(&ok.body));
    {
        let stored = sink.0.lock().unwrap();
        assert_eq!(stored.len(), 1);
        assert_eq!(stored[0].task.as_str(), "cup_handle");
        assert_eq!(stored[0].clicks.len(), 2);
    }

    let cleared = state(&request(addr, "POST", "/api/reset", Some(TOKEN), None).await);
    assert_eq!((cleared.clicks.len(), cleared.area), (0, 0));
    let _ = stop.send(());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refuses_missing_tokens_and_bad_input() {
    let (addr, server, sink, stop) = start().await;
    server.set_frame(frame()).unwrap();
    let none = request(addr, "GET", "/api/state", None, None).await;
    assert_eq!(none.status, 401);
    assert!(none.headers.to_ascii_lowercase().contains("www-authenticate: bearer"));
    assert_eq!(request(addr, "GET", "/api/state", Some("wrong-token-0123456789"), None).await.status, 401);
    assert_eq!(request(addr, "POST", "/api/click", Some("x"), Some(r#"{"x":1,"y":1,"positive":true}"#)).await.status, 401);

    // Outside the frame, malformed, unknown fields, too large.
    assert_eq!(request(addr, "POST", "/api/click", Some(TOKEN), Some(r#"{"x":96,"y":0,"positive":true}"#)).await.status, 400);
    assert!(request(addr, "POST", "/api/click", Some(TOKEN), Some(r#"{"x":-1,"y":0,"positive":true}"#)).await.status >= 400);
    assert!(request(addr, "POST", "/api/click", Some(TOKEN), Some("not json")).await.status >= 400);
    assert!(request(addr, "POST", "/api/click", Some(TOKEN), Some(r#"{"x":1,"y":1,"positive":true,"z":1}"#)).await.status >= 400);
    let huge = format!(r#"{{"task":"{}"}}"#, "a".repeat(64 * 1024));
    assert_eq!(request(addr, "POST", "/api/accept", Some(TOKEN), Some(&huge)).await.status, 413);

    // Accepting an empty mask or a name that escapes the store is refused.
    assert_eq!(request(addr, "POST", "/api/accept", Some(TOKEN), Some(r#"{"task":"cup"}"#)).await.status, 400);
    state(&request(addr, "POST", "/api/click", Some(TOKEN), Some(r#"{"x":48,"y":32,"positive":true}"#)).await);
    for bad in ["../etc", "a/b", "..", ""] {
        let body = serde_json::json!({ "task": bad }).to_string();
        assert_eq!(request(addr, "POST", "/api/accept", Some(TOKEN), Some(&body)).await.status, 400, "{bad:?}");
    }
    assert!(sink.0.lock().unwrap().is_empty());
    let _ = stop.send(());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn review_mode_starts_from_the_prediction() {
    let (addr, server, sink, stop) = start().await;
    let prediction: Vec<f32> = (0..96 * 64).map(|i| if (30..66).contains(&(i % 96)) && (16..48).contains(&(i / 96)) { 0.8 } else { 0.1 }).collect();
    server.set_frame_with_prediction(frame(), Some(ProbabilityMap::new(96, 64, prediction).unwrap())).unwrap();
    let s = state(&request(addr, "GET", "/api/state", Some(TOKEN), None).await);
    assert!(s.reviewing);
    assert!(s.clicks.is_empty());
    assert!((1000..1300).contains(&s.area), "area {}", s.area);
    let ok = request(addr, "POST", "/api/accept", Some(TOKEN), Some(r#"{"task":"review"}"#)).await;
    assert_eq!(ok.status, 200);
    assert_eq!(sink.0.lock().unwrap()[0].clicks.len(), 0);
    // A prediction of the wrong size is refused.
    assert!(server.set_frame_with_prediction(frame(), Some(ProbabilityMap::new(2, 2, vec![0.0; 4]).unwrap())).is_err());
    let _ = stop.send(());
}
