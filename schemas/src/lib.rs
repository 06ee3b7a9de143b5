//! gasflow's messages: one Arrow schema per message type, carried as Arrow IPC streams so that
//! any Arrow reader (pyarrow, a dora node) can decode them, plus the small header that travels
//! in the Zenoh attachment and the key-expression layout.
//!
//! Decoding untrusted bytes never panics: every length and type is checked, and a failure is a
//! [`DecodeError`] that says what was wrong.

mod columns;
pub mod header;
pub mod ipc;
pub mod keys;
pub mod messages;
pub mod metatrain;

pub use header::{Header, HeaderError};
pub use ipc::{
    Compression, DecodeError, decode, decode_batch, encode, encode_batch, encode_segments,
    encode_segments_compressed, kind_of,
};
pub use messages::{
    AdaptationState, AdaptationStatus, Click, Clicks, Demonstration, ExecutionResult, Frame,
    GRASP_ARRAY_LEN, GraspSet, Mask, Message, MessageKind,
};
pub use metatrain::{MetaTask, MetaTaskResult, MetaWeights, TrainProgress};
