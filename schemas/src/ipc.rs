//! Arrow IPC stream encoding of messages. A payload is one IPC stream holding one record batch.

use std::panic::{AssertUnwindSafe, catch_unwind};

use arrow_array::RecordBatch;
use arrow_buffer::Buffer;
use arrow_ipc::reader::StreamDecoder;
use arrow_ipc::writer::{StreamEncoder, StreamWriter};

use crate::{Message, MessageKind};

#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("not a valid Arrow IPC stream: {0}")]
    Ipc(String),
    #[error("the Arrow IPC stream holds no record batch")]
    Empty,
    #[error("the Arrow IPC stream holds more than one record batch")]
    TrailingData,
    #[error("the schema carries no `gasflow.kind` metadata naming a known message kind")]
    UnknownKind,
    #[error("expected a {expected} message, found a {found} message")]
    WrongKind {
        expected: MessageKind,
        found: MessageKind,
    },
    #[error("the schema does not match a {expected} message: found {found}")]
    Schema {
        expected: MessageKind,
        found: String,
    },
    #[error("a message is one row, found {0}")]
    Rows(usize),
    #[error("field `{field}` {what}")]
    Field { field: String, what: String },
}

impl DecodeError {
    /// Column `field` is not what was expected: it `what`.
    pub(crate) fn field(field: &str, what: impl Into<String>) -> Self {
        Self::Field {
            field: field.to_string(),
            what: what.into(),
        }
    }
}

/// Encodes a record batch as an Arrow IPC stream.
pub fn encode_batch(batch: &RecordBatch) -> Vec<u8> {
    let size = batch.get_array_memory_size() + 4096;
    let mut writer = StreamWriter::try_new(Vec::with_capacity(size), &batch.schema())
        .expect("writing to a Vec cannot fail");
    writer.write(batch).expect("writing to a Vec cannot fail");
    writer.into_inner().expect("writing to a Vec cannot fail")
}

/// Encodes a message as an Arrow IPC stream.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    encode_batch(&message.to_batch())
}

/// Arrow IPC buffer compression of a message, for outputs that cross a slow link. Lossless;
/// any Arrow IPC reader (pyarrow too) decompresses it, and [`decode`] does so on its own.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Compression {
    /// Buffers as they are: zero-copy, for links inside a machine or a LAN.
    #[default]
    None,
    /// LZ4 frames: fast, about half the bytes of camera images.
    Lz4,
    /// Zstandard (level 1): slower, fewer bytes.
    Zstd,
}

impl Compression {
    pub const ALL: [Compression; 3] = [Self::None, Self::Lz4, Self::Zstd];

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Lz4 => "lz4",
            Self::Zstd => "zstd",
        }
    }

    /// The names, for messages: "none, lz4, zstd".
    pub fn names() -> String {
        Self::ALL.map(Self::name).join(", ")
    }
}

/// Encodes a message as the segments of an Arrow IPC stream, without copying its buffers:
/// the large arrays (pixels, depth) are shared with the message. Concatenated, the segments
/// are exactly [`encode`]'s bytes.
pub fn encode_segments<M: Message>(message: &M) -> Vec<Buffer> {
    encode_segments_compressed(message, Compression::None)
}

/// [`encode_segments`] with the stream's buffers compressed (copied, then, as compressed).
pub fn encode_segments_compressed<M: Message>(
    message: &M,
    compression: Compression,
) -> Vec<Buffer> {
    let batch = message.to_batch();
    let codec = match compression {
        Compression::None => None,
        Compression::Lz4 => Some(arrow_ipc::CompressionType::LZ4_FRAME),
        Compression::Zstd => Some(arrow_ipc::CompressionType::ZSTD),
    };
    let options = arrow_ipc::writer::IpcWriteOptions::default()
        .try_with_compression(codec)
        .expect("the IPC version supports buffer compression");
    let mut encoder = StreamEncoder::try_new_with_options(&batch.schema(), options)
        .expect("message schemas are IPC-compatible");
    let mut segments = encoder
        .encode(&batch)
        .expect("a message batch always encodes");
    segments.extend(encoder.finish().expect("ending a stream cannot fail"));
    segments
}

/// Decodes an Arrow IPC stream holding exactly one record batch. Arrays share `bytes`.
pub fn decode_batch(bytes: Buffer) -> Result<RecordBatch, DecodeError> {
    // arrow validates what it decodes; the guard turns any panic it might still have on
    // adversarial input into an error instead of taking the node down.
    catch_unwind(AssertUnwindSafe(|| decode_batch_unguarded(bytes))).unwrap_or_else(|_| {
        Err(DecodeError::Ipc(
            "the decoder rejected malformed input".into(),
        ))
    })
}

fn decode_batch_unguarded(mut bytes: Buffer) -> Result<RecordBatch, DecodeError> {
    let mut decoder = StreamDecoder::new();
    let mut batch = None;
    while !bytes.is_empty() {
        let before = bytes.len();
        match decoder
            .decode(&mut bytes)
            .map_err(|e| DecodeError::Ipc(e.to_string()))?
        {
            Some(b) if batch.is_none() => batch = Some(b),
            Some(_) => return Err(DecodeError::TrailingData),
            None if bytes.len() == before => break,
            None => {}
        }
    }
    decoder
        .finish()
        .map_err(|e| DecodeError::Ipc(e.to_string()))?;
    let batch = batch.ok_or(DecodeError::Empty)?;
    // A fully validated batch: offsets in bounds, lengths consistent.
    batch
        .columns()
        .iter()
        .try_for_each(|c| c.to_data().validate_full())
        .map_err(|e| DecodeError::Ipc(e.to_string()))?;
    Ok(batch)
}

/// The message kind a decoded batch declares in its schema metadata.
pub fn kind_of(batch: &RecordBatch) -> Result<MessageKind, DecodeError> {
    batch
        .schema()
        .metadata()
        .get("gasflow.kind")
        .and_then(|k| MessageKind::from_name(k))
        .ok_or(DecodeError::UnknownKind)
}

/// Decodes a message of type `M` from an Arrow IPC stream.
pub fn decode<M: Message>(bytes: Buffer) -> Result<M, DecodeError> {
    let batch = decode_batch(bytes)?;
    let found = kind_of(&batch)?;
    if found != M::KIND {
        return Err(DecodeError::WrongKind {
            expected: M::KIND,
            found,
        });
    }
    M::from_batch(&batch)
}
