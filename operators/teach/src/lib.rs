//! gasflow teaching, in two rooms and two operators:
//! - [`segmenter`]: click segmentation without learned weights ([`ClickSession`]) and the
//!   standard click protocol that measures it ([`segmenter::noc`]); plain data, no network.
//! - [`web`]: the teaching HTTP API with its page ([`web::TeachServer`]), token auth, TLS, the
//!   per-teacher click sessions and the durable task store ([`TaskStore`]).
//! - [`web_operator`]: the `teach/web` dataflow operator, serving [`web`] on a dataflow's frames.
//! - [`simulated_operator`]: the `teach/simulated` operator, teaching with the click protocol.
//!
//! Besides: the errors ([`error`]). The `gasflow bench clicks` command that measures the
//! segmenter is in the `gasflow` binary.

pub mod error;
pub mod segmenter;
pub mod simulated_operator;
pub mod web;
pub mod web_operator;

pub use error::TeachError;
pub use segmenter::click_segmenter::{Click, ImageIndex, Segmentation, SegmenterConfig};
pub use segmenter::click_session::ClickSession;
pub use segmenter::raster::{Mask, ProbabilityMap, RgbImage};
pub use web::task_store::TaskStore;
pub use web_operator::SPEC;
