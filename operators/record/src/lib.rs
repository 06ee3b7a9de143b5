//! Sink operators.

pub mod files;
