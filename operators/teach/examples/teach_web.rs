//! The teaching page on its own, serving one PNG as the camera frame and printing accepted
//! demonstrations (no task store, no dataflow). From the repository root, with the real
//! GraspNet frame of the test fixtures:
//! `GASFLOW_TOKEN=some-long-secret-token cargo run -p gasflow-teach --example teach_web -- tests/fixtures/graspnet-example/color.png`
//! then open http://127.0.0.1:8080 and enter the token.

use std::sync::Arc;

use anyhow::Context;
use gasflow_teach::web::auth::TokenSet;
use gasflow_teach::web::{Demonstration, DemonstrationSink, TeachServer};
use gasflow_teach::{RgbImage, SegmenterConfig};

struct PrintSink;

impl DemonstrationSink for PrintSink {
    fn store(&self, d: &Demonstration) -> anyhow::Result<()> {
        println!(
            "accepted: task {} frame {} with {} clicks, {} object pixels",
            d.task,
            d.frame_id,
            d.clicks.len(),
            d.mask.area()
        );
        Ok(())
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let path = std::env::args()
        .nth(1)
        .context("usage: teach_web IMAGE.png [LISTEN]")?;
    let listen = std::env::args()
        .nth(2)
        .unwrap_or_else(|| "127.0.0.1:8080".into());
    let token = std::env::var("GASFLOW_TOKEN")
        .context("set GASFLOW_TOKEN to the access token (at least 16 bytes)")?;
    let img = image::open(&path)
        .with_context(|| format!("decoding {path}"))?
        .to_rgb8();
    let (w, h) = img.dimensions();
    let server = TeachServer::new(
        TokenSet::from_tokens(&[token])?,
        Arc::new(PrintSink),
        SegmenterConfig::default(),
    );
    server.set_frame(RgbImage::new(w, h, img.into_raw())?)?;
    println!("serving on http://{listen}");
    server
        .bind_and_serve(
            listen
                .parse()
                .with_context(|| format!("listen address {listen}"))?,
            async {
                let _ = tokio::signal::ctrl_c().await;
            },
        )
        .await?;
    Ok(())
}
