//! Click segmentation without learned weights, and the standard click protocol that measures it:
//! plain functions on plain images and masks ([`raster`]), no network and nothing of the web side.
//!
//! Per image, once: Lab colours ([`lab`]), SLIC superpixels ([`slic`]) and their region graph
//! ([`region_graph`]). Per click: geodesic distances, GrabCut rounds with colour models
//! ([`colour_model`]) and graph cuts ([`max_flow`]), then a pixel band refinement; all in
//! [`click_segmenter`], with the click history in [`click_session`]. The protocol ([`noc`])
//! places its clicks by an exact distance transform ([`distance_transform`]).

pub mod click_segmenter;
pub mod click_session;
pub mod colour_model;
pub mod distance_transform;
pub mod lab;
pub mod max_flow;
pub mod noc;
pub mod raster;
pub mod region_graph;
pub mod slic;
