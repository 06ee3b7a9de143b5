//! `teach/web`: serves the teaching page and its API ([`crate::web`]) while it receives the
//! dataflow's camera frames, the task model's predictions and its adaptation status per task; every accepted demonstration is
//! first written durably to the task store ([`crate::web::task_store`]), then published on the
//! `demonstration` output, and only then acknowledged to the browser. When every input is closed
//! the HTTP server shuts down (gracefully, up to [`SHUTDOWN_GRACE`]) and the operator returns.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use gasflow_node::{
    Input, Node, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, PortSpec, Ports,
    param_defaults, parse_params,
};
use gasflow_schemas::{AdaptationStatus, Frame, Mask, MessageKind};
use serde::{Deserialize, Serialize, Serializer};
use tokio::sync::{mpsc, oneshot};

use crate::segmenter::click_segmenter::SegmenterConfig;
use crate::segmenter::raster::{ProbabilityMap, RgbImage};
use crate::web::auth::TokenSet;
use crate::web::serve::HttpLimits;
use crate::web::session_table::SessionLimits;
use crate::web::task_store::TaskStore;
use crate::web::tls::TlsParams;
use crate::web::{DEFAULT_MAX_BODY_BYTES, FrameOrigin, PublishRequest, TeachServer};

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "teach/web",
    summary: "Serves the teaching page: clicks segment the grasp area on the newest frame; accepted masks are stored in the task store and published as demonstrations.",
    inputs: Ports::Fixed {
        ports: &[
            PortSpec {
                name: "frame",
                kind: MessageKind::Frame,
                doc: "camera frames; the newest is offered to the teacher",
            },
            PortSpec {
                name: "prediction",
                kind: MessageKind::Mask,
                doc: "the task model's predicted grasp area on a frame (matched by scene and frame index), for review mode",
            },
            PortSpec {
                name: "status",
                kind: MessageKind::AdaptationStatus,
                doc: "the few-shot model's adaptation to each task (adapting, adapted, failed), shown in the task picker",
            },
        ],
        required: &["frame"],
    },
    outputs: &[PortSpec {
        name: "demonstration",
        kind: MessageKind::Demonstration,
        doc: "each accepted demonstration, published after it is stored",
    }],
    params: &[
        ParamDoc::optional(
            "listen",
            "address",
            "where the page and its API are served; plain HTTP unless `tls` is given, so without `tls` keep it on loopback (or behind a TLS proxy)",
        ),
        ParamDoc::optional(
            "tls",
            "mapping {cert: PATH, key: PATH}",
            "serve HTTPS with this PEM certificate chain (server certificate first) and PEM private key (PKCS#8, RSA or EC); the files are read when the operator starts; without it, plain HTTP",
        ),
        ParamDoc::required(
            "store",
            "path",
            "data/tasks",
            "the task store directory (one Parquet file per demonstration); created if missing",
        ),
        ParamDoc::optional(
            "tokens_file",
            "path",
            "access tokens, one per line (blank lines and # comments ignored); kept only hashed",
        ),
        ParamDoc::optional(
            "tokens",
            "list of strings",
            "access tokens given inline (each at least 16 bytes); tokens_file or tokens is required",
        ),
        ParamDoc::optional(
            "max_body_bytes",
            "integer",
            "largest request body the API accepts (413 beyond)",
        ),
        ParamDoc::optional(
            "segmenter",
            "mapping",
            "click segmentation constants (SegmenterConfig)",
        ),
        ParamDoc::optional(
            "sessions",
            "mapping {max_sessions, idle_seconds, max_per_token}",
            "one click session per browser tab (or per token for clients without the X-Gasflow-Session header); beyond max_sessions a new one gets 503 until one has been unused for idle_seconds; a token's session beyond max_per_token (default 4) drops that token's least recently used one",
        ),
        ParamDoc::optional(
            "http",
            "mapping {max_connections, header_read_timeout_s, request_timeout_s}",
            "the server's bounds: connections open at once (more are closed at accept), seconds to send a request's headers (slower clients are cut off), seconds to answer a request, its body included (503 beyond)",
        ),
    ],
    param_defaults: param_defaults::<Params>,
    source: false,
    build,
};

/// How long in-flight requests may take to finish once the inputs closed.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(5);

/// Serialised (for `gasflow operators`' defaults) with the inline tokens hidden.
#[derive(Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Default `127.0.0.1:8080`: loopback only unless the dataflow says otherwise.
    #[serde(default = "default_listen")]
    pub listen: SocketAddr,
    pub store: PathBuf,
    #[serde(default)]
    pub tokens_file: Option<PathBuf>,
    #[serde(default, serialize_with = "hidden_tokens")]
    pub tokens: Vec<String>,
    /// Default [`DEFAULT_MAX_BODY_BYTES`] (16 KiB): clicks and task names are tiny.
    #[serde(default = "default_max_body_bytes")]
    pub max_body_bytes: usize,
    #[serde(default)]
    pub segmenter: SegmenterConfig,
    /// Default none: plain HTTP. With it, HTTPS only (plain HTTP on the port is refused).
    #[serde(default)]
    pub tls: Option<TlsParams>,
    /// Default 16 sessions, 4 a token, dropped after 900 s unused.
    #[serde(default)]
    pub sessions: SessionLimits,
    /// Default 256 connections, 10 s to send the headers, 30 s to answer.
    #[serde(default)]
    pub http: HttpLimits,
}

/// One `hidden` per inline token: neither printed nor serialised.
fn hidden_tokens<S: Serializer>(tokens: &[String], s: S) -> Result<S::Ok, S::Error> {
    s.collect_seq(tokens.iter().map(|_| "hidden"))
}

/// Never prints the inline tokens.
impl std::fmt::Debug for Params {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Params")
            .field("listen", &self.listen)
            .field("store", &self.store)
            .field("tokens_file", &self.tokens_file)
            .field("tokens", &format_args!("[{} hidden]", self.tokens.len()))
            .field("max_body_bytes", &self.max_body_bytes)
            .field("segmenter", &self.segmenter)
            .field("tls", &self.tls)
            .field("sessions", &self.sessions)
            .field("http", &self.http)
            .finish()
    }
}

fn default_listen() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 8080))
}

fn default_max_body_bytes() -> usize {
    DEFAULT_MAX_BODY_BYTES
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    if p.tokens_file.is_none() && p.tokens.is_empty() {
        return Err(ParamsError::at(
            params.span(),
            "params: give `tokens_file` or `tokens`: remote teachers need an access token",
        ));
    }
    if !p.tokens.is_empty() {
        TokenSet::from_tokens(&p.tokens)
            .map_err(|e| ParamsError::at(params.span(), format!("params.tokens: {e}")))?;
    }
    if p.max_body_bytes < 1024 {
        return Err(ParamsError::at(
            params.span(),
            "params.max_body_bytes: at least 1024 bytes are needed for the API's bodies",
        ));
    }
    if p.sessions.max_sessions == 0 || p.sessions.idle_seconds == 0 || p.sessions.max_per_token == 0
    {
        return Err(ParamsError::at(
            params.span(),
            "params.sessions: max_sessions, idle_seconds and max_per_token must be at least 1",
        ));
    }
    p.http
        .check()
        .map_err(|e| ParamsError::at(params.span(), format!("params.{e}")))?;
    if let Some(tls) = &p.tls {
        for (field, path) in [("cert", &tls.cert), ("key", &tls.key)] {
            if path.as_os_str().is_empty() {
                return Err(ParamsError::at(
                    params.span(),
                    format!("params.tls.{field}: give the path of a PEM file"),
                ));
            }
        }
    }
    Ok(Box::new(TeachWeb { params: p }))
}

pub struct TeachWeb {
    pub params: Params,
}

impl Operator for TeachWeb {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(run(self.params, node))
    }
}

/// Reads a tokens file: one token per line; blank lines and lines starting with `#` are skipped.
/// A file that others may read is used, with a warning.
pub fn read_tokens_file(path: &Path) -> anyhow::Result<Vec<String>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("teach/web: cannot read tokens_file {}", path.display()))?;
    if let Some(mode) = readable_by_others(path) {
        tracing::warn!(
            "teach/web: tokens_file {} can be read by others (mode {mode:o}): anyone on this machine can teach with its tokens; `chmod 600` it",
            path.display()
        );
    }
    Ok(text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(str::to_string)
        .collect())
}

/// The file's permission bits when users other than its owner may read it.
pub fn readable_by_others(path: &Path) -> Option<u32> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        let mode = std::fs::metadata(path).ok()?.permissions().mode() & 0o777;
        (mode & 0o044 != 0).then_some(mode)
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        None
    }
}

fn token_set(p: &Params) -> anyhow::Result<TokenSet> {
    let mut tokens = p.tokens.clone();
    if let Some(file) = &p.tokens_file {
        let from_file = read_tokens_file(file)?;
        anyhow::ensure!(
            !from_file.is_empty(),
            "teach/web: tokens_file {} holds no token",
            file.display()
        );
        tokens.extend(from_file);
    }
    let what = p
        .tokens_file
        .as_ref()
        .map_or("params.tokens".to_string(), |f| {
            format!("the tokens ({})", f.display())
        });
    TokenSet::from_tokens(&tokens).with_context(|| format!("teach/web: {what}"))
}

/// Runs the operator: the HTTP server on `params.listen`, and the node's inputs.
pub async fn run(params: Params, node: Node) -> anyhow::Result<()> {
    let listener = tokio::net::TcpListener::bind(params.listen)
        .await
        .with_context(|| format!("teach/web: cannot listen on {}", params.listen))?;
    run_on(params, node, listener).await
}

/// As [`run`], on a listener the caller bound (tests bind port 0).
pub async fn run_on(
    mut params: Params,
    mut node: Node,
    listener: tokio::net::TcpListener,
) -> anyhow::Result<()> {
    let tokens = token_set(&params)?;
    params.tokens = Vec::new(); // from here on only the hashes are kept
    let tls = match &params.tls {
        None => None,
        Some(t) => Some(crate::web::tls::server_config(t).context("teach/web: params.tls")?),
    };
    let store = params.store.clone();
    let store = tokio::task::spawn_blocking(move || TaskStore::open(&store))
        .await?
        .with_context(|| {
            format!(
                "teach/web: cannot open the task store {}",
                params.store.display()
            )
        })?;
    let store = Arc::new(store);
    let (publish_tx, mut publish_rx) = mpsc::channel::<PublishRequest>(4);
    let server =
        TeachServer::with_publisher(tokens, store.clone(), publish_tx, params.segmenter.clone())
            .with_max_body_bytes(params.max_body_bytes)
            .with_http_limits(params.http)
            .with_session_limits(params.sessions);
    let address = listener.local_addr().ok();
    tracing::info!(
        node = node.id(),
        "teach/web: serving the teaching page on {}://{}",
        if tls.is_some() { "https" } else { "http" },
        address.map_or("?".into(), |a| a.to_string())
    );

    let (stop, stopped) = oneshot::channel::<()>();
    let stopped = async move {
        let _ = stopped.await;
    };
    let mut http = match tls {
        None => tokio::spawn(server.clone().serve(listener, stopped)),
        Some(config) => tokio::spawn(server.clone().serve_tls(listener, config, stopped)),
    };
    send_stored(store.clone(), &node).await?;
    // An upstream that comes back (segment restarted, or the link to its machine was down)
    // may have missed demonstrations: they are all sent again, and it skips those it has.
    let mut returns = node.upstream_returns();
    let mut stop = Some(stop);
    let mut deadline = None;
    let result: anyhow::Result<()> = loop {
        tokio::select! {
            input = node.recv(), if stop.is_some() => match input {
                Ok(Some(input)) => handle_input(&server, &input),
                Ok(None) => {
                    tracing::info!(node = node.id(), "teach/web: inputs closed, stopping the HTTP server");
                    let _ = stop.take().map(|s| s.send(()));
                    deadline = Some(tokio::time::Instant::now() + SHUTDOWN_GRACE);
                }
                Err(e) => break Err(anyhow::Error::from(e).context("teach/web")),
            },
            Ok(()) = returns.changed() => {
                tracing::info!(node = node.id(), "teach/web: an upstream came back: sending the stored demonstrations again");
                if let Err(e) = send_stored(store.clone(), &node).await {
                    break Err(e);
                }
            }
            Some(request) = publish_rx.recv() => {
                let d = &request.demonstration;
                let sent = node.send("demonstration", d, d.accepted_ns).await.map_err(|e| e.to_string());
                match &sent {
                    Ok(seq) => tracing::info!(task = %d.task, id = %d.id, seq, "teach/web: demonstration published"),
                    Err(e) => tracing::error!(task = %d.task, id = %d.id, "teach/web: publishing the demonstration failed: {e}"),
                }
                let _ = request.done.send(sent);
            }
            served = &mut http => break match served {
                Ok(Ok(())) if stop.is_none() => Ok(()),
                Ok(Ok(())) => Err(anyhow::anyhow!("teach/web: the HTTP server stopped before the inputs closed")),
                Ok(Err(e)) => Err(anyhow::Error::from(e).context("teach/web: the HTTP server failed")),
                Err(e) => Err(anyhow::anyhow!("teach/web: the HTTP server task failed: {e}")),
            },
            () = sleep_until(deadline) => {
                tracing::warn!(node = node.id(), "teach/web: requests still open {SHUTDOWN_GRACE:?} after the inputs closed: closing them");
                break Ok(());
            }
        }
    };
    http.abort();
    result
}

/// Sends every stored demonstration again, oldest first per task: after a restart (or a crash)
/// the model downstream starts with none, and re-adapts to all that teachers gave, one stored
/// but never published (an accept answered 502) included. Consumers skip ids they already
/// have. A file that cannot be read is named in the log and left out.
async fn send_stored(store: Arc<TaskStore>, node: &Node) -> anyhow::Result<()> {
    let stored = tokio::task::spawn_blocking(move || {
        let mut all = Vec::new();
        for task in store.tasks()? {
            let name = crate::web::task_name::TaskName::parse(&task.name)?;
            let read = store.read_task(&name)?;
            for e in &read.errors {
                tracing::warn!("teach/web: a stored demonstration is not sent again: {e}");
            }
            all.extend(read.demonstrations);
        }
        Ok::<_, crate::web::task_store::StoreError>(all)
    })
    .await?
    .context("teach/web: reading the task store")?;
    for d in &stored {
        node.send("demonstration", d, d.accepted_ns)
            .await
            .with_context(|| format!("teach/web: sending stored demonstration {} again", d.id))?;
    }
    if !stored.is_empty() {
        tracing::info!(
            node = node.id(),
            "teach/web: the store's {} demonstrations sent again for the model to adapt to",
            stored.len()
        );
    }
    Ok(())
}

async fn sleep_until(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}

/// Feeds one input to the server. Bad messages are logged and skipped: one broken frame must
/// not take the teacher's page down.
fn handle_input(server: &TeachServer, input: &Input) {
    let outcome = match input.port.as_str() {
        "frame" => input.decode::<Frame>().map_err(anyhow::Error::from).and_then(|f| {
            let origin = FrameOrigin { scene: f.scene.clone(), frame_index: f.index };
            server.set_frame_from(frame_image(&f)?, origin)?;
            Ok(())
        }),
        "prediction" => input.decode::<Mask>().map_err(anyhow::Error::from).and_then(|m| {
            let origin = FrameOrigin { scene: m.scene.clone(), frame_index: m.frame_index };
            match server.offer_prediction(&origin, m.task.clone(), prediction_map(&m)?)? {
                Some(_) => {}
                None => tracing::debug!(scene = %m.scene, frame = m.frame_index, "teach/web: prediction for a frame no longer held: ignored"),
            }
            Ok(())
        }),
        "status" => input.decode::<AdaptationStatus>().map_err(anyhow::Error::from).and_then(|s| {
            if !server.set_adaptation_status(&s)? {
                tracing::debug!(task = %s.task, state = %s.state, "teach/web: adaptation status older than the one held: ignored");
            }
            Ok(())
        }),
        other => Err(anyhow::anyhow!("unexpected input port `{other}`")),
    };
    if let Err(e) = outcome {
        tracing::warn!(port = %input.port, producer = %input.header.producer, seq = input.header.sequence, "teach/web: skipping a message: {e:#}");
    }
}

/// The frame's RGB8 pixels as the segmenter's image.
pub fn frame_image(frame: &Frame) -> anyhow::Result<RgbImage> {
    Ok(RgbImage::new(
        frame.width,
        frame.height,
        frame.rgb.as_slice().to_vec(),
    )?)
}

/// A predicted mask as a probability map: its `probability` column (value / 255) when present,
/// else the 0 / 255 mask itself.
pub fn prediction_map(mask: &Mask) -> anyhow::Result<ProbabilityMap> {
    let values = mask.probability.as_deref().unwrap_or(mask.mask.as_slice());
    Ok(ProbabilityMap::new(
        mask.width,
        mask.height,
        values.iter().map(|&v| f32::from(v) / 255.0).collect(),
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn build_from(yaml: &str) -> Result<Params, ParamsError> {
        let node = marked_yaml::parse_yaml(0, yaml).unwrap();
        build(&node)?;
        parse_params(&node)
    }

    #[test]
    fn params_have_documented_defaults_and_refuse_unknown_fields() {
        let p = build_from("store: data/tasks\ntokens_file: secrets/teach-tokens\n").unwrap();
        assert_eq!(p.listen, "127.0.0.1:8080".parse().unwrap());
        assert_eq!(p.max_body_bytes, 16 * 1024);
        assert_eq!(
            p.sessions,
            SessionLimits {
                max_sessions: 16,
                idle_seconds: 900,
                max_per_token: 4,
            }
        );
        assert_eq!(p.http, HttpLimits::default());
        let e =
            build_from("store: s\ntokens: [abcdefghijklmnop]\nhttp: { request_timeout_s: .nan }\n")
                .unwrap_err();
        assert!(
            e.message.contains("http.request_timeout_s"),
            "{}",
            e.message
        );
        let q = build_from("store: s\ntokens: [abcdefghijklmnop]\nsessions: { max_sessions: 4 }\n")
            .unwrap();
        assert_eq!((q.sessions.max_sessions, q.sessions.idle_seconds), (4, 900));
        assert!(
            build_from("store: s\ntokens: [abcdefghijklmnop]\nsessions: { max_sessions: 0 }\n")
                .unwrap_err()
                .message
                .contains("sessions")
        );
        assert!(
            build_from("store: s\ntokens: [abcdefghijklmnop]\nsessions: { max: 4 }\n").is_err()
        );
        assert_eq!(p.store, PathBuf::from("data/tasks"));
        let p =
            build_from("store: s\nlisten: \"0.0.0.0:9000\"\ntokens: [abcdefghijklmnop]\n").unwrap();
        assert_eq!(p.listen.port(), 9000);
        assert!(
            build_from("store: s\ntokens: [short]\n")
                .unwrap_err()
                .message
                .contains("tokens")
        );
        assert!(
            build_from("store: s\n")
                .unwrap_err()
                .message
                .contains("tokens_file")
        );
        assert!(
            build_from("tokens: [abcdefghijklmnop]\n")
                .unwrap_err()
                .message
                .contains("store")
        );
        assert!(build_from("store: s\ntokens: [abcdefghijklmnop]\nport: 1\n").is_err());
        assert!(build_from("store: s\ntokens: [abcdefghijklmnop]\nlisten: nowhere\n").is_err());
        // TLS: the shape is checked, the files are not touched.
        let p = build_from(
            "store: s\ntokens: [abcdefghijklmnop]\ntls: { cert: no/such/cert.pem, key: no/such/key.pem }\n",
        )
        .unwrap();
        assert_eq!(
            p.tls,
            Some(TlsParams {
                cert: "no/such/cert.pem".into(),
                key: "no/such/key.pem".into()
            })
        );
        assert!(
            build_from("store: s\ntokens: [abcdefghijklmnop]\ntls: { cert: c.pem }\n").is_err()
        );
        assert!(
            build_from("store: s\ntokens: [abcdefghijklmnop]\ntls: { cert: c, key: k, ca: x }\n")
                .is_err()
        );
        assert!(
            build_from("store: s\ntokens: [abcdefghijklmnop]\ntls: { cert: \"\", key: k }\n")
                .unwrap_err()
                .message
                .contains("tls.cert")
        );
    }

    #[cfg(unix)]
    #[test]
    fn a_tokens_file_others_can_read_is_noticed() {
        use std::os::unix::fs::PermissionsExt as _;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokens");
        std::fs::write(&path, "first-token-0123456789\n").unwrap();
        let chmod = |mode| std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode));
        chmod(0o600).unwrap();
        assert_eq!(readable_by_others(&path), None);
        chmod(0o644).unwrap();
        assert_eq!(readable_by_others(&path), Some(0o644));
        chmod(0o640).unwrap();
        assert_eq!(readable_by_others(&path), Some(0o640));
    }

    #[test]
    fn tokens_file_skips_blanks_and_comments() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokens");
        std::fs::write(
            &path,
            "# teachers\n\n  first-token-0123456789  \nsecond-token-0123456789\n",
        )
        .unwrap();
        assert_eq!(
            read_tokens_file(&path).unwrap(),
            vec!["first-token-0123456789", "second-token-0123456789"]
        );
        let p = Params {
            listen: default_listen(),
            store: dir.path().join("store"),
            tokens_file: Some(path),
            tokens: vec![],
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            segmenter: SegmenterConfig::default(),
            tls: None,
            sessions: SessionLimits::default(),
            http: HttpLimits::default(),
        };
        let set = token_set(&p).unwrap();
        let shown = format!(
            "{:?}",
            Params {
                tokens: vec!["inline-secret-0123456789".into()],
                ..p.clone()
            }
        );
        assert!(
            !shown.contains("inline-secret") && shown.contains("1 hidden"),
            "{shown}"
        );
        let serialised = serde_json::to_string(&Params {
            tokens: vec!["inline-secret-0123456789".into()],
            ..p.clone()
        })
        .unwrap();
        assert!(
            !serialised.contains("inline-secret") && serialised.contains(r#""tokens":["hidden"]"#),
            "{serialised}"
        );
        assert!(set.accepts("second-token-0123456789"));
        assert!(!set.accepts("third-token-0123456789"));
    }

    #[test]
    fn predictions_use_the_probability_column_when_present() {
        let mut m = Mask {
            scene: "s".into(),
            frame_index: 1,
            task: None,
            width: 2,
            height: 1,
            mask: vec![0, 255],
            probability: None,
        };
        assert_eq!(prediction_map(&m).unwrap().data, vec![0.0, 1.0]);
        m.probability = Some(vec![51, 204]);
        assert_eq!(prediction_map(&m).unwrap().data, vec![0.2, 0.8]);
    }
}
