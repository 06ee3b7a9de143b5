//! What travels between two operators: a `Frame` and a `GraspSet` encoded as Arrow IPC streams
//! and decoded back, the Arrow schema a frame carries, the header that rides in the Zenoh
//! attachment (round-tripped too), and bad bytes refused with an error instead of a panic.
//!
//! `cargo run -p gasflow-schemas --example message_roundtrip [-- frame.arrows]`
//!
//! With a path, the frame's bytes are written there, for any Arrow reader, e.g. pyarrow:
//! `pyarrow.ipc.open_stream(open("frame.arrows", "rb")).read_all()`.

use arrow_buffer::{Buffer, ScalarBuffer};
use gasflow_schemas::{Frame, GraspSet, Header, Message, MessageKind, decode, encode};

/// A 4 x 3 pixel frame: a colour gradient, a depth ramp from 600 mm, Kinect-like intrinsics.
fn small_frame() -> Frame {
    let (width, height) = (4u32, 3u32);
    let rgb: Vec<u8> = (0..width * height)
        .flat_map(|i| [(i * 20) as u8, 128, 255 - (i * 20) as u8])
        .collect();
    let depth: Vec<u16> = (0..width * height).map(|i| 600 + i as u16).collect();
    Frame {
        scene: "scene_0000".into(),
        camera: "kinect".into(),
        index: 7,
        width,
        height,
        rgb: Buffer::from_vec(rgb),
        depth: ScalarBuffer::from(depth),
        depth_scale: 1000.0,
        intrinsics: [631.5, 0.0, 2.0, 0.0, 631.2, 1.5, 0.0, 0.0, 1.0],
        // The camera 0.7 m above the table, looking straight down.
        extrinsics: [
            1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.7, 0.0, 0.0, 0.0, 1.0,
        ],
    }
}

/// Two grasps in graspnetAPI's 17 floats: score, width, height, depth, R (9), t (3), object id.
fn small_grasp_set() -> GraspSet {
    let grasp = |score: f32, x: f32| {
        let mut a = [0.0f32; 17];
        a[..4].copy_from_slice(&[score, 0.05, 0.02, 0.02]);
        // R = identity: approach along the camera's x.
        for i in 0..3 {
            a[4 + 4 * i] = 1.0;
        }
        a[13..16].copy_from_slice(&[x, 0.0, 0.6]);
        a[16] = 3.0;
        a
    };
    let tcp = |x: f64| {
        [
            1.0, 0.0, 0.0, x, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.2, 0.0, 0.0, 0.0, 1.0,
        ]
    };
    GraspSet {
        scene: "scene_0000".into(),
        frame_index: 7,
        task: Some("mug_handle".into()),
        grasps: vec![grasp(0.9, 0.01), grasp(0.7, -0.02)],
        tcp_in_base: vec![tcp(0.5), tcp(0.45)],
        reason: None,
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frame = small_frame();
    println!("The Arrow schema of a `frame` message (one row per message):");
    let schema = Frame::schema();
    for field in schema.fields() {
        println!("  {:<12} {}", field.name(), field.data_type());
    }
    let mut metadata: Vec<_> = schema.metadata().iter().collect();
    metadata.sort();
    println!("  metadata: {metadata:?}");

    let bytes = encode(&frame);
    println!(
        "\nframe {}x{} ({} RGB bytes, {} depth values) -> {} bytes of Arrow IPC stream",
        frame.width,
        frame.height,
        frame.rgb.len(),
        frame.depth.len(),
        bytes.len()
    );
    let back: Frame = decode(Buffer::from_vec(bytes.clone()))?;
    println!(
        "decoded back: scene {}, frame {}, depth[0] {} mm; equal to the original: {}",
        back.scene,
        back.index,
        back.depth[0],
        back == frame
    );
    assert_eq!(back, frame, "the frame did not round-trip");

    let set = small_grasp_set();
    let set_bytes = encode(&set);
    let set_back: GraspSet = decode(Buffer::from_vec(set_bytes.clone()))?;
    println!(
        "grasp set of {} grasps -> {} bytes; decoded back equal: {} (best score {}, task {:?})",
        set.grasps.len(),
        set_bytes.len(),
        set_back == set,
        set_back.grasps[0][0],
        set_back.task
    );
    assert_eq!(set_back, set, "the grasp set did not round-trip");

    // The header is not in the payload: it is the Zenoh attachment of each sample.
    let header = Header {
        sequence: 41,
        capture_time_ns: 1_700_000_000_123_456_789,
        producer: "camera".into(),
        kind: Some(MessageKind::Frame),
        end_of_stream: false,
    };
    let header_bytes = header.to_bytes();
    let header_back = Header::from_bytes(&header_bytes)?;
    println!(
        "\nheader (sequence {}, producer `{}`, kind {}) -> {} bytes, magic {:?}; round-trips: {}",
        header.sequence,
        header.producer,
        MessageKind::Frame,
        header_bytes.len(),
        String::from_utf8_lossy(&header_bytes[..4]),
        header_back == header
    );
    assert_eq!(header_back, header, "the header did not round-trip");
    let end = Header {
        kind: None,
        end_of_stream: true,
        ..header
    };
    println!(
        "an end-of-stream marker is a header with no payload: end_of_stream {}",
        Header::from_bytes(&end.to_bytes())?.end_of_stream
    );

    // Untrusted bytes: each failure is an error that says what was wrong.
    println!("\nrefused, with their errors:");
    let half = Buffer::from_vec(bytes[..bytes.len() / 2].to_vec());
    println!(
        "  half a frame:              {}",
        decode::<Frame>(half).unwrap_err()
    );
    println!(
        "  a frame read as grasp set: {}",
        decode::<GraspSet>(Buffer::from_vec(bytes.clone())).unwrap_err()
    );
    println!(
        "  a header cut short:        {}",
        Header::from_bytes(&header_bytes[..10]).unwrap_err()
    );

    match std::env::args().nth(1) {
        Some(path) => {
            std::fs::write(&path, &bytes)?;
            println!(
                "\nwrote the frame's {} bytes to {path}; in Python:\n  import pyarrow.ipc as ipc\n  \
                 table = ipc.open_stream(open({path:?}, \"rb\")).read_all()\n  \
                 print(table.schema.metadata, table.column(\"depth\")[0])",
                bytes.len()
            );
        }
        None => println!(
            "\nThese bytes are a plain Arrow IPC stream: add `-- frame.arrows` to write them and read \
             them with pyarrow.ipc.open_stream(open(\"frame.arrows\", \"rb\")).read_all()"
        ),
    }
    Ok(())
}
