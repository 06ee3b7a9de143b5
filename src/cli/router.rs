//! `gasflow router`: the Zenoh router of a cloud-edge deployment, embedded in gasflow so that
//! it is always the Zenoh version the nodes speak (a separate `zenohd` must match it to the
//! minor version) and is installed with them. It routes between the machines' sessions (in
//! client mode) and applies the access control and mutual TLS of its configuration.

use std::path::PathBuf;

use anyhow::bail;

#[derive(clap::Args)]
pub struct RouterArgs {
    /// The router's Zenoh configuration (JSON5): listen endpoints, TLS files, access control.
    #[arg(long, default_value = "deploy/cloud-edge/router.json5")]
    pub config: PathBuf,
}

pub async fn run_router(args: &RouterArgs) -> anyhow::Result<()> {
    let problems = crate::dataflow::deployment::config_problems("router", &args.config);
    if !problems.is_empty() {
        bail!("{}: {}", args.config.display(), problems.join("; "));
    }
    let mut config = zenoh::Config::from_file(&args.config).map_err(|e| {
        anyhow::anyhow!(
            "cannot load the Zenoh configuration {}: {e}",
            args.config.display()
        )
    })?;
    let mode = config.get_json("mode").unwrap_or_default();
    if !matches!(mode.trim_matches('"'), "" | "null" | "router") {
        bail!(
            "{}: mode is {mode}; a router's configuration says mode: \"router\"",
            args.config.display()
        );
    }
    config
        .insert_json5("mode", "\"router\"")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let listen = config.get_json("listen/endpoints").unwrap_or_default();
    let acl = config
        .get_json("access_control/enabled")
        .is_ok_and(|v| v == "true");
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("cannot start the router: {e}"))?;
    tracing::info!(
        zid = %session.zid(),
        "router up, listening on {listen}, access control {}",
        if acl { "on" } else { "OFF: every session may publish and subscribe to anything" }
    );
    crate::runtime::shutdown_signal().await;
    tracing::info!("router: stopping");
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the router: {e}"))
}
