//! The `execute/ros2` executor's encoding: ROS 2 messages as CDR (little endian, with the 4-byte
//! encapsulation header `00 01 00 00`), the payloads `zenoh-bridge-ros2dds` carries. Alignment
//! of each primitive is to its size, counted from the end of the encapsulation header.
//!
//! - `geometry_msgs/msg/PoseStamped`: `std_msgs/Header` (`builtin_interfaces/Time` stamp:
//!   int32 sec, uint32 nanosec; string frame_id) and `Pose` (float64 x, y, z; quaternion
//!   float64 x, y, z, w).
//! - The gripper command mirrors `franka_msgs/action/Grasp` goal: float64 width,
//!   `GraspEpsilon` (float64 inner, outer), float64 speed, float64 force.

use serde::{Deserialize, Serialize};

/// CDR little-endian encapsulation header.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// `builtin_interfaces/Time`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the Unix epoch (seconds saturate at `i32::MAX`).
    pub fn from_nanos(ns: u64) -> Time {
        Time {
            sec: (ns / 1_000_000_000).min(i32::MAX as u64) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub stamp: Time,
    pub frame_id: String,
    pub position: [f64; 3],
    /// Unit quaternion x, y, z, w.
    pub orientation: [f64; 4],
}

/// The gripper command sent with a pose (the `franka_msgs/action/Grasp` goal's fields).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GripperCommand {
    /// Opening to grasp at, metres.
    pub width: f64,
    /// Tolerated deviation below / above `width`, metres.
    pub epsilon_inner: f64,
    pub epsilon_outer: f64,
    /// Closing speed, m/s.
    pub speed: f64,
    /// Grasping force, newtons.
    pub force: f64,
}

/// Decoding a CDR payload failed.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    #[error("payload ends at byte {len}, {needed} more needed for {field}")]
    Truncated {
        field: &'static str,
        len: usize,
        needed: usize,
    },
    #[error("encapsulation header {0:02x?} is not CDR little endian (00 01 00 00)")]
    BadHeader([u8; 4]),
    #[error("string {field} is not NUL-terminated UTF-8")]
    BadString { field: &'static str },
}

/// Writes CDR primitives after the encapsulation header, aligned to their size.
struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    fn new() -> Self {
        Writer {
            buf: CDR_LE_HEADER.to_vec(),
        }
    }
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        // Length counts the terminating NUL.
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < 4 {
            return Err(CdrError::Truncated {
                field: "encapsulation header",
                len: buf.len(),
                needed: 4 - buf.len(),
            });
        }
        let h = [buf[0], buf[1], buf[2], buf[3]];
        if h != CDR_LE_HEADER {
            return Err(CdrError::BadHeader(h));
        }
        Ok(Reader { buf, pos: 4 })
    }
    fn take(&mut self, n: usize, align: usize, field: &'static str) -> Result<&'a [u8], CdrError> {
        let pad = (align - (self.pos - 4) % align) % align;
        let end = self.pos.saturating_add(pad + n);
        if end > self.buf.len() {
            return Err(CdrError::Truncated {
                field,
                len: self.buf.len(),
                needed: end.saturating_sub(self.buf.len()),
            });
        }
        let s = &self.buf[self.pos + pad..end];
        self.pos = end;
        Ok(s)
    }
    fn u32(&mut self, f: &'static str) -> Result<u32, CdrError> {
        let b = self.take(4, 4, f)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn i32(&mut self, f: &'static str) -> Result<i32, CdrError> {
        Ok(self.u32(f)? as i32)
    }
    fn f64(&mut self, f: &'static str) -> Result<f64, CdrError> {
        let b = self.take(8, 8, f)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(f64::from_le_bytes(a))
    }
    fn string(&mut self, f: &'static str) -> Result<String, CdrError> {
        let n = self.u32(f)? as usize;
        let b = self.take(n, 1, f)?;
        match b.split_last() {
            Some((0, s)) => {
                String::from_utf8(s.to_vec()).map_err(|_| CdrError::BadString { field: f })
            }
            _ => Err(CdrError::BadString { field: f }),
        }
    }
}

impl PoseStamped {
    /// CDR bytes, encapsulation header included.
    pub fn to_cdr(&self) -> Vec<u8> {
        let mut w = Writer::new();
        w.i32(self.stamp.sec);
        w.u32(self.stamp.nanosec);
        w.string(&self.frame_id);
        for v in self.position {
            w.f64(v);
        }
        for v in self.orientation {
            w.f64(v);
        }
        w.buf
    }

    /// Decodes CDR bytes; never panics on bad input.
    pub fn from_cdr(bytes: &[u8]) -> Result<PoseStamped, CdrError> {
        let mut r = Reader::new(bytes)?;
        let sec = r.i32("header.stamp.sec")?;
        let nanosec = r.u32("header.stamp.nanosec")?;
        let frame_id = r.string("header.frame_id")?;
        let mut position = [0.0; 3];
        for v in position.iter_mut() {
            *v = r.f64("pose.position")?;
        }
        let mut orientation = [0.0; 4];
        for v in orientation.iter_mut() {
            *v = r.f64("pose.orientation")?;
        }
        Ok(PoseStamped {
            stamp: Time { sec, nanosec },
            frame_id,
            position,
            orientation,
        })
    }
}

impl GripperCommand {
    /// Defaults for a grasp of `width` metres: epsilon 5 mm both ways, 0.1 m/s, 20 N.
    pub fn for_width(width: f64) -> GripperCommand {
        GripperCommand {
            width,
            epsilon_inner: 0.005,
            epsilon_outer: 0.005,
            speed: 0.1,
            force: 20.0,
        }
    }

    /// CDR bytes, encapsulation header included: five float64.
    pub fn to_cdr(&self) -> Vec<u8> {
        let mut w = Writer::new();
        for v in [
            self.width,
            self.epsilon_inner,
            self.epsilon_outer,
            self.speed,
            self.force,
        ] {
            w.f64(v);
        }
        w.buf
    }

    pub fn from_cdr(bytes: &[u8]) -> Result<GripperCommand, CdrError> {
        let mut r = Reader::new(bytes)?;
        Ok(GripperCommand {
            width: r.f64("width")?,
            epsilon_inner: r.f64("epsilon.inner")?,
            epsilon_outer: r.f64("epsilon.outer")?,
            speed: r.f64("speed")?,
            force: r.f64("force")?,
        })
    }
}

/// The Zenoh key `zenoh-bridge-ros2dds` uses for a ROS 2 topic: the name without its leading
/// slash (`/gasflow/grasp_pose` -> `gasflow/grasp_pose`).
pub fn zenoh_key_for_topic(topic: &str) -> &str {
    topic.trim_start_matches('/')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_stamped_bytes_match_the_ros2_wire_layout() {
        let msg = PoseStamped {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: "base".into(),
            position: [1.0, -2.0, 0.5],
            orientation: [0.0, 0.0, 0.0, 1.0],
        };
        let mut expected: Vec<u8> = vec![0x00, 0x01, 0x00, 0x00]; // CDR_LE
        expected.extend([1, 0, 0, 0]); // sec = 1                     offset 0
        expected.extend([2, 0, 0, 0]); // nanosec = 2                 offset 4
        expected.extend([5, 0, 0, 0]); // frame_id length incl. NUL  offset 8
        expected.extend(b"base\0"); //                                offset 12..17
        expected.extend([0; 7]); // pad to 8 for float64              offset 17..24
        expected.extend([0, 0, 0, 0, 0, 0, 0xf0, 0x3f]); // x = 1.0   offset 24
        expected.extend([0, 0, 0, 0, 0, 0, 0x00, 0xc0]); // y = -2.0
        expected.extend([0, 0, 0, 0, 0, 0, 0xe0, 0x3f]); // z = 0.5
        expected.extend([0; 8]); // qx = 0
        expected.extend([0; 8]); // qy = 0
        expected.extend([0; 8]); // qz = 0
        expected.extend([0, 0, 0, 0, 0, 0, 0xf0, 0x3f]); // qw = 1.0
        assert_eq!(msg.to_cdr(), expected);
        assert_eq!(expected.len(), 4 + 80);
        assert_eq!(PoseStamped::from_cdr(&expected), Ok(msg));
    }

    #[test]
    fn an_aligned_frame_id_needs_no_padding() {
        // "panda_link0" + NUL = 12 bytes: the string ends at offset 24, already 8-aligned.
        let msg = PoseStamped {
            stamp: Time::from_nanos(3_000_000_007),
            frame_id: "panda_link0".into(),
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        };
        let b = msg.to_cdr();
        assert_eq!(&b[4..12], &[3, 0, 0, 0, 7, 0, 0, 0]);
        assert_eq!(&b[12..16], &[12, 0, 0, 0]);
        assert_eq!(&b[16..28], b"panda_link0\0");
        assert_eq!(b.len(), 4 + 24 + 56);
        assert_eq!(&b[b.len() - 8..], &1.0f64.to_le_bytes());
    }

    #[test]
    fn gripper_command_is_five_float64() {
        let c = GripperCommand::for_width(0.04);
        let b = c.to_cdr();
        assert_eq!(b.len(), 4 + 40);
        assert_eq!(&b[..4], &CDR_LE_HEADER);
        assert_eq!(&b[4..12], &0.04f64.to_le_bytes());
        assert_eq!(GripperCommand::from_cdr(&b), Ok(c));
    }

    /// 2000 seeded corruptions of each message (flipped bytes, cuts, random lengths and
    /// tails): decoding returns, never panics, and what decodes survives a round trip.
    #[test]
    fn seeded_corruptions_never_panic() {
        let pose = PoseStamped {
            stamp: Time { sec: 3, nanosec: 4 },
            frame_id: "panda_link0".into(),
            position: [0.1, 0.2, 0.3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        }
        .to_cdr();
        let gripper = GripperCommand::for_width(0.05).to_cdr();
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for good in [&pose, &gripper] {
            for _ in 0..2000 {
                let mut b = good.clone();
                for _ in 0..1 + next() % 4 {
                    let i = next() as usize % b.len();
                    b[i] = next() as u8;
                }
                match next() % 3 {
                    0 => b.truncate(next() as usize % (b.len() + 1)),
                    1 => b.extend((0..next() % 64).map(|_| next() as u8)),
                    _ => {}
                }
                // Bytes, not values, are compared: a corrupted float may be NaN.
                if let Ok(p) = PoseStamped::from_cdr(&b) {
                    let again = p.to_cdr();
                    assert_eq!(PoseStamped::from_cdr(&again).map(|q| q.to_cdr()), Ok(again));
                }
                if let Ok(g) = GripperCommand::from_cdr(&b) {
                    let again = g.to_cdr();
                    assert_eq!(
                        GripperCommand::from_cdr(&again).map(|q| q.to_cdr()),
                        Ok(again)
                    );
                }
            }
        }
    }

    #[test]
    fn bad_bytes_are_errors_not_panics() {
        let good = PoseStamped {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: "base".into(),
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        }
        .to_cdr();
        for n in 0..good.len() {
            assert!(PoseStamped::from_cdr(&good[..n]).is_err());
        }
        assert!(matches!(
            PoseStamped::from_cdr(&[0, 0, 0, 0, 1]),
            Err(CdrError::BadHeader(_))
        ));
        let mut huge = good.clone();
        huge[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(PoseStamped::from_cdr(&huge).is_err());
        assert_eq!(
            zenoh_key_for_topic("/gasflow/grasp_pose"),
            "gasflow/grasp_pose"
        );
    }
}
