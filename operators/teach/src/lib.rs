//! gasflow teaching: click segmentation without learned weights ([`ClickSession`]), the standard
//! click protocol that measures it ([`noc`]), the `gasflow bench clicks` command ([`cli`]), and
//! the teaching HTTP API with its page ([`web_api`]), the durable task store ([`task_store`]) and
//! the `teach/web` dataflow operator ([`web_operator`]).

pub mod auth;
pub mod cli;
pub mod click_segmenter;
pub mod click_session;
pub mod colour_model;
pub mod distance_transform;
pub mod error;
pub mod lab;
pub mod max_flow;
pub mod noc;
pub mod raster;
pub mod region_graph;
pub mod session_table;
pub mod simulated_teacher;
pub mod slic;
pub mod task_name;
pub mod task_store;
pub mod tls;
pub mod web_api;
pub mod web_operator;

pub use click_segmenter::{Click, ImageIndex, Segmentation, SegmenterConfig};
pub use click_session::ClickSession;
pub use error::TeachError;
pub use raster::{Mask, ProbabilityMap, RgbImage};
pub use task_store::TaskStore;
pub use web_operator::SPEC;
