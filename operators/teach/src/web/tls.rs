//! Optional TLS for the teaching server (rustls with the `ring` provider, the one zenoh already
//! compiles): the PEM files are read once at start, and handshakes run concurrently off the
//! accept loop, so a slow or silent client never holds the next teacher's connection back.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use rustls::ServerConfig;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use serde::{Deserialize, Serialize};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Semaphore, mpsc};
use tokio_rustls::TlsAcceptor;
use tokio_rustls::server::TlsStream;

/// `tls:` in the params of `teach/web`: the certificate chain and its private key, PEM files.
#[derive(Clone, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TlsParams {
    /// PEM file with the server certificate first, then any intermediates.
    pub cert: PathBuf,
    /// PEM file with the private key: PKCS#8 (`BEGIN PRIVATE KEY`), PKCS#1 RSA
    /// (`BEGIN RSA PRIVATE KEY`) or SEC1 EC (`BEGIN EC PRIVATE KEY`); the first one is used.
    pub key: PathBuf,
}

/// What can be wrong with the certificate or key files.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("cannot read the TLS {what} file {path}: {source}")]
    Read {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the TLS cert file {path} is not a PEM certificate chain: {detail}")]
    BadCertificate { path: PathBuf, detail: String },
    #[error("the TLS cert file {path} holds no `BEGIN CERTIFICATE` block")]
    NoCertificate { path: PathBuf },
    #[error(
        "the TLS key file {path} holds no PEM private key (PKCS#8, RSA or EC) that can be parsed: {detail}"
    )]
    BadKey { path: PathBuf, detail: String },
    #[error("the TLS key {key} does not fit the certificate {cert}: {source}")]
    Rejected {
        cert: PathBuf,
        key: PathBuf,
        source: rustls::Error,
    },
}

/// How long a client may take to finish its TLS handshake.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// Handshakes in progress at once; further connections wait in the kernel's backlog.
pub const MAX_PENDING_HANDSHAKES: usize = 64;

/// rustls with *ring*, given explicitly (the process-wide default is ambiguous when some
/// dependency also enables aws-lc-rs). rustls 0.23.48 deprecates *ring*'s provider because it
/// lacks post-quantum key exchange; aws-lc-rs would add a C and CMake build to every checkout, and
/// zenoh already compiles *ring*, so we keep it (X25519 and the NIST curves, TLS 1.2 and 1.3).
#[allow(deprecated)]
pub fn crypto_provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

/// Reads the certificate chain and key named by `params` into a server configuration that
/// speaks HTTP/1.1 (the only protocol the server has), TLS 1.2 and 1.3.
pub fn server_config(params: &TlsParams) -> Result<Arc<ServerConfig>, TlsError> {
    let read = |what, path: &Path| {
        std::fs::read(path).map_err(|source| TlsError::Read {
            what,
            path: path.to_path_buf(),
            source,
        })
    };
    let cert_pem = read("cert", &params.cert)?;
    let key_pem = read("key", &params.key)?;
    let chain = CertificateDer::pem_slice_iter(&cert_pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| TlsError::BadCertificate {
            path: params.cert.clone(),
            detail: e.to_string(),
        })?;
    if chain.is_empty() {
        return Err(TlsError::NoCertificate {
            path: params.cert.clone(),
        });
    }
    let key = PrivateKeyDer::from_pem_slice(&key_pem).map_err(|e| TlsError::BadKey {
        path: params.key.clone(),
        detail: e.to_string(),
    })?;
    let rejected = |source| TlsError::Rejected {
        cert: params.cert.clone(),
        key: params.key.clone(),
        source,
    };
    let mut config = ServerConfig::builder_with_provider(crypto_provider())
        .with_safe_default_protocol_versions()
        .map_err(rejected)?
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .map_err(rejected)?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(Arc::new(config))
}

/// A TCP listener that hands out TLS streams whose handshake has finished; an
/// [`axum::serve::Listener`]. Failed or timed-out handshakes are logged at debug level and
/// dropped (a plain-HTTP client on the TLS port just sees its connection closed).
pub struct TlsListener {
    ready: mpsc::Receiver<(TlsStream<TcpStream>, SocketAddr)>,
    local: SocketAddr,
    accept_loop: tokio::task::JoinHandle<()>,
}

impl TlsListener {
    pub fn new(listener: TcpListener, config: Arc<ServerConfig>) -> std::io::Result<Self> {
        let local = listener.local_addr()?;
        let acceptor = TlsAcceptor::from(config);
        let (tx, ready) = mpsc::channel(MAX_PENDING_HANDSHAKES);
        let pending = Arc::new(Semaphore::new(MAX_PENDING_HANDSHAKES));
        let accept_loop = tokio::spawn(async move {
            loop {
                let Ok(permit) = pending.clone().acquire_owned().await else {
                    return;
                };
                let (tcp, peer) = match listener.accept().await {
                    Ok(c) => c,
                    Err(e) => {
                        // As axum's own accept loop: out of file descriptors and the like.
                        tracing::warn!("teach/web: accepting a connection failed: {e}");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    }
                };
                let (acceptor, tx) = (acceptor.clone(), tx.clone());
                tokio::spawn(async move {
                    let _permit = permit;
                    match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(tcp)).await {
                        Ok(Ok(tls)) => {
                            let _ = tx.send((tls, peer)).await;
                        }
                        Ok(Err(e)) => {
                            tracing::debug!(%peer, "teach/web: TLS handshake failed: {e}")
                        }
                        Err(_) => tracing::debug!(
                            %peer,
                            "teach/web: TLS handshake not done in {HANDSHAKE_TIMEOUT:?}: closed"
                        ),
                    }
                });
            }
        });
        Ok(Self {
            ready,
            local,
            accept_loop,
        })
    }
}

impl Drop for TlsListener {
    fn drop(&mut self) {
        self.accept_loop.abort();
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.ready.recv().await {
            Some(connection) => connection,
            // The accept loop only ends when the listener is dropped.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        Ok(self.local)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_and_unparsable_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let cert = dir.path().join("cert.pem");
        let key = dir.path().join("key.pem");
        let params = TlsParams {
            cert: cert.clone(),
            key: key.clone(),
        };
        let e = server_config(&params).unwrap_err().to_string();
        assert!(
            e.contains("cert file") && e.contains(&cert.display().to_string()),
            "{e}"
        );
        std::fs::write(&cert, "not a certificate\n").unwrap();
        std::fs::write(&key, "not a key\n").unwrap();
        let e = server_config(&params).unwrap_err().to_string();
        assert!(
            e.contains("no `BEGIN CERTIFICATE`") && e.contains(&cert.display().to_string()),
            "{e}"
        );
        let generated = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
        std::fs::write(&cert, generated.cert.pem()).unwrap();
        let e = server_config(&params).unwrap_err().to_string();
        assert!(
            e.contains("key file") && e.contains(&key.display().to_string()),
            "{e}"
        );
        // A key of another certificate.
        let other = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
        std::fs::write(&key, other.signing_key.serialize_pem()).unwrap();
        let e = server_config(&params).unwrap_err().to_string();
        assert!(e.contains("does not fit"), "{e}");
        std::fs::write(&key, generated.signing_key.serialize_pem()).unwrap();
        let config = server_config(&params).unwrap();
        assert_eq!(config.alpn_protocols, vec![b"http/1.1".to_vec()]);
    }
}
