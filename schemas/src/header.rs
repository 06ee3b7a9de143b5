//! The message header, sent as the Zenoh attachment of every sample.
//!
//! Layout (little-endian), 24 bytes plus the producer's name:
//! `b"GFH1"` | flags u8 | kind u8 | reserved u16 | sequence u64 | capture time u64 (ns since the
//! Unix epoch) | producer length u16 | producer UTF-8 bytes.
//! Flag bit 0 marks the end of a stream: the producer will send nothing more on that key.

use crate::MessageKind;

const MAGIC: &[u8; 4] = b"GFH1";
const FIXED_LEN: usize = 4 + 1 + 1 + 2 + 8 + 8 + 2;
const FLAG_END_OF_STREAM: u8 = 1;

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Header {
    /// Position of this message in its output's stream, from 0.
    pub sequence: u64,
    /// When the data was captured (for a frame) or produced, ns since the Unix epoch.
    pub capture_time_ns: u64,
    /// The node that produced the message.
    pub producer: String,
    /// The kind of the payload; `None` on an end-of-stream marker.
    pub kind: Option<MessageKind>,
    /// The producer will send nothing more on this output.
    pub end_of_stream: bool,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum HeaderError {
    #[error("header too short: {0} bytes, at least {FIXED_LEN} expected")]
    TooShort(usize),
    #[error("not a gasflow header (magic bytes {0:02x?}, expected \"GFH1\")")]
    BadMagic([u8; 4]),
    #[error("unknown message kind code {0}")]
    UnknownKind(u8),
    #[error("producer name is {declared} bytes but only {available} follow")]
    TruncatedProducer { declared: usize, available: usize },
    #[error("producer name is not UTF-8")]
    ProducerNotUtf8,
}

impl Header {
    pub fn to_bytes(&self) -> Vec<u8> {
        let producer = self.producer.as_bytes();
        let producer = &producer[..producer.len().min(u16::MAX as usize)];
        let mut out = Vec::with_capacity(FIXED_LEN + producer.len());
        out.extend_from_slice(MAGIC);
        out.push(if self.end_of_stream {
            FLAG_END_OF_STREAM
        } else {
            0
        });
        out.push(self.kind.map_or(0, MessageKind::code));
        out.extend_from_slice(&[0, 0]);
        out.extend_from_slice(&self.sequence.to_le_bytes());
        out.extend_from_slice(&self.capture_time_ns.to_le_bytes());
        out.extend_from_slice(&(producer.len() as u16).to_le_bytes());
        out.extend_from_slice(producer);
        out
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, HeaderError> {
        if bytes.len() < FIXED_LEN {
            return Err(HeaderError::TooShort(bytes.len()));
        }
        let magic: [u8; 4] = bytes[0..4].try_into().expect("4 bytes");
        if &magic != MAGIC {
            return Err(HeaderError::BadMagic(magic));
        }
        let flags = bytes[4];
        let kind = match bytes[5] {
            0 => None,
            code => Some(MessageKind::from_code(code).ok_or(HeaderError::UnknownKind(code))?),
        };
        let sequence = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
        let capture_time_ns = u64::from_le_bytes(bytes[16..24].try_into().expect("8 bytes"));
        let declared = u16::from_le_bytes(bytes[24..26].try_into().expect("2 bytes")) as usize;
        let rest = &bytes[FIXED_LEN..];
        if rest.len() < declared {
            return Err(HeaderError::TruncatedProducer {
                declared,
                available: rest.len(),
            });
        }
        let producer = std::str::from_utf8(&rest[..declared])
            .map_err(|_| HeaderError::ProducerNotUtf8)?
            .to_string();
        Ok(Self {
            sequence,
            capture_time_ns,
            producer,
            kind,
            end_of_stream: flags & FLAG_END_OF_STREAM != 0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_truncation() {
        let h = Header {
            sequence: 42,
            capture_time_ns: 1_700_000_000_123_456_789,
            producer: "camera".into(),
            kind: Some(MessageKind::Frame),
            end_of_stream: false,
        };
        let bytes = h.to_bytes();
        assert_eq!(Header::from_bytes(&bytes).unwrap(), h);
        for n in 0..bytes.len() {
            assert!(
                Header::from_bytes(&bytes[..n]).is_err(),
                "prefix of {n} bytes accepted"
            );
        }
        let eos = Header {
            kind: None,
            end_of_stream: true,
            ..h
        };
        assert_eq!(Header::from_bytes(&eos.to_bytes()).unwrap(), eos);
    }
}
