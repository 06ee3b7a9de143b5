//! Sink operators: [`files_operator`] is `record/files`, every message written to a directory a
//! person can open.

pub mod files_operator;
