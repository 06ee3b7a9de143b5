//! The teaching API over real HTTPS on loopback, with a certificate generated for the test
//! (rcgen): a client that trusts it gets 401 without a token and 200 with one; plain HTTP to
//! the TLS port gets no HTTP answer; the operator refuses to start on a missing key file, naming
//! it, and serves HTTPS with `tls` in its params.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

use gasflow_node::{NodeWiring, declare_node};
use gasflow_schemas::MessageKind;
use gasflow_teach::web::auth::TokenSet;
use gasflow_teach::web::tls::{TlsParams, server_config};
use gasflow_teach::web::{Demonstration, DemonstrationSink, TeachServer};
use gasflow_teach::web_operator::{Params, run_on};
use gasflow_teach::{RgbImage, SegmenterConfig};
use rustls::pki_types::{CertificateDer, ServerName};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

const TOKEN: &str = "tls-test-token-0123456789";

struct NoSink;

impl DemonstrationSink for NoSink {
    fn store(&self, _: &Demonstration) -> anyhow::Result<()> {
        Ok(())
    }
}

/// A self-signed certificate for `localhost` written as PEM files into `dir`; returns the
/// params and the certificate (for the client's trust store).
fn certificate(dir: &Path) -> (TlsParams, CertificateDer<'static>) {
    let generated = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let params = TlsParams {
        cert: dir.join("cert.pem"),
        key: dir.join("key.pem"),
    };
    std::fs::write(&params.cert, generated.cert.pem()).unwrap();
    std::fs::write(&params.key, generated.signing_key.serialize_pem()).unwrap();
    (params, generated.cert.der().clone())
}

fn connector(trusted: CertificateDer<'static>) -> tokio_rustls::TlsConnector {
    let mut roots = rustls::RootCertStore::empty();
    roots.add(trusted).unwrap();
    let config =
        rustls::ClientConfig::builder_with_provider(gasflow_teach::web::tls::crypto_provider())
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_root_certificates(roots)
            .with_no_client_auth();
    tokio_rustls::TlsConnector::from(Arc::new(config))
}

/// One HTTP/1.1 request with `Connection: close` on `stream`; the status, or None when the
/// answer is not HTTP.
async fn exchange<S: AsyncRead + AsyncWrite + Unpin>(
    mut stream: S,
    path: &str,
    token: Option<&str>,
) -> Option<u16> {
    let mut req = format!("GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n");
    if let Some(t) = token {
        req += &format!("Authorization: Bearer {t}\r\n");
    }
    req += "\r\n";
    stream.write_all(req.as_bytes()).await.ok()?;
    let mut raw = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match stream.read(&mut buf).await {
            Ok(0) => break,
            Ok(n) => raw.extend_from_slice(&buf[..n]),
            // A peer that closes without close_notify, or resets: what we have is the answer.
            Err(_) => break,
        }
    }
    let text = String::from_utf8_lossy(&raw);
    if !text.starts_with("HTTP/1.1 ") {
        return None;
    }
    text.split_whitespace().nth(1)?.parse().ok()
}

async fn https(
    addr: SocketAddr,
    connector: &tokio_rustls::TlsConnector,
    path: &str,
    token: Option<&str>,
) -> Option<u16> {
    let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    let tls = connector
        .connect(ServerName::try_from("localhost").unwrap(), tcp)
        .await
        .expect("the TLS handshake with the trusted certificate");
    exchange(tls, path, token).await
}

async fn plain_http(addr: SocketAddr, path: &str) -> Option<u16> {
    let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    exchange(tcp, path, Some(TOKEN)).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_api_over_https_needs_the_token_and_refuses_plain_http() {
    let dir = tempfile::tempdir().unwrap();
    let (tls, trusted) = certificate(dir.path());
    let server = TeachServer::new(
        TokenSet::from_tokens(&[TOKEN]).unwrap(),
        Arc::new(NoSink),
        SegmenterConfig::default(),
    );
    server
        .set_frame(RgbImage::new(8, 8, vec![100; 8 * 8 * 3]).unwrap())
        .unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let served = tokio::spawn(
        server.serve_tls(listener, server_config(&tls).unwrap(), async {
            let _ = stopped.await;
        }),
    );

    // A client that would hang in the handshake must not hold the others back.
    let silent = tokio::net::TcpStream::connect(addr).await.unwrap();
    let c = connector(trusted.clone());
    assert_eq!(https(addr, &c, "/api/state", None).await, Some(401));
    assert_eq!(https(addr, &c, "/api/state", Some(TOKEN)).await, Some(200));
    assert_eq!(https(addr, &c, "/", None).await, Some(200));
    assert_eq!(plain_http(addr, "/api/state").await, None);
    // A client that does not trust the certificate fails the handshake.
    let other = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let untrusting = connector(other.cert.der().clone());
    let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    assert!(
        untrusting
            .connect(ServerName::try_from("localhost").unwrap(), tcp)
            .await
            .is_err()
    );
    // Still serving after the failures.
    assert_eq!(https(addr, &c, "/api/state", Some(TOKEN)).await, Some(200));
    drop(silent);
    stop.send(()).unwrap();
    tokio::time::timeout(std::time::Duration::from_secs(5), served)
        .await
        .expect("graceful shutdown")
        .unwrap()
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_operator_names_a_missing_key_and_serves_https() {
    let session = zenoh::open(gasflow_node::loopback_config()).await.unwrap();
    let wiring = |id: &str| {
        NodeWiring::new(
            "teach-tls-test",
            id,
            &[("frame", "camera", "frame")],
            &[("demonstration", MessageKind::Demonstration)],
        )
    };
    let dir = tempfile::tempdir().unwrap();
    let (tls, trusted) = certificate(dir.path());
    let params = |tls: TlsParams| Params {
        listen: "127.0.0.1:0".parse().unwrap(),
        store: dir.path().join("tasks"),
        tokens_file: None,
        tokens: vec![TOKEN.into()],
        max_body_bytes: 16 * 1024,
        segmenter: SegmenterConfig::default(),
        tls: Some(tls),
        sessions: Default::default(),
        http: Default::default(),
    };

    let missing = TlsParams {
        key: dir.path().join("missing-key.pem"),
        ..tls.clone()
    };
    let (node, _token) = declare_node(&session, &wiring("teach_missing"))
        .await
        .unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let e = run_on(params(missing), node, listener).await.unwrap_err();
    let e = format!("{e:#}");
    assert!(
        e.contains("missing-key.pem") && e.contains("key file"),
        "{e}"
    );

    let (node, _token) = declare_node(&session, &wiring("teach")).await.unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let operator = tokio::spawn(run_on(params(tls), node, listener));
    let c = connector(trusted);
    assert_eq!(https(addr, &c, "/api/state", None).await, Some(401));
    // No frame yet: the API answers (409), over TLS.
    assert_eq!(https(addr, &c, "/api/state", Some(TOKEN)).await, Some(409));
    assert_eq!(plain_http(addr, "/api/state").await, None);
    operator.abort();
}
