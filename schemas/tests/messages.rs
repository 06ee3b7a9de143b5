//! Every message survives an encode / decode round trip, and no byte string makes decoding
//! panic: truncations, bit flips and random bytes all come back as errors.

use arrow_buffer::{Buffer, ScalarBuffer};
use gasflow_schemas::*;
use rand::{Rng, SeedableRng, rngs::StdRng};

fn frame(width: u32, height: u32) -> Frame {
    let n = (width * height) as usize;
    Frame {
        scene: "scene_0000".into(),
        camera: "kinect".into(),
        index: 7,
        width,
        height,
        rgb: Buffer::from_vec((0..n * 3).map(|i| (i % 251) as u8).collect::<Vec<u8>>()),
        depth: ScalarBuffer::from((0..n).map(|i| (i % 4000) as u16).collect::<Vec<u16>>()),
        depth_scale: 1000.0,
        intrinsics: [631.55, 0.0, 638.43, 0.0, 631.21, 366.5, 0.0, 0.0, 1.0],
        extrinsics: std::array::from_fn(|i| if i % 5 == 0 { 1.0 } else { 0.01 * i as f64 }),
    }
}

fn clicks() -> Vec<Click> {
    vec![
        Click {
            x: 1,
            y: 2,
            positive: true,
        },
        Click {
            x: 3,
            y: 0,
            positive: false,
        },
    ]
}

fn samples() -> Vec<(MessageKind, Vec<u8>)> {
    let mask = Mask {
        scene: "s".into(),
        frame_index: 3,
        task: Some("cup_handle".into()),
        width: 4,
        height: 3,
        mask: vec![0, 255, 0, 255, 0, 0, 0, 0, 255, 255, 255, 0],
        probability: Some((0..12).map(|i| i * 20).collect()),
    };
    let demo = Demonstration {
        task: "cup_handle".into(),
        id: "d1".into(),
        scene: "s".into(),
        frame_index: 3,
        width: 4,
        height: 3,
        rgb: vec![9; 36],
        mask: mask.mask.clone(),
        clicks: clicks(),
        accepted_ns: 123,
    };
    let grasps = GraspSet {
        scene: "s".into(),
        frame_index: 3,
        task: None,
        grasps: vec![
            std::array::from_fn(|i| i as f32),
            std::array::from_fn(|i| -(i as f32)),
        ],
        tcp_in_base: vec![[1.0; 16], [2.0; 16]],
        reason: None,
    };
    let result = ExecutionResult {
        scene: "s".into(),
        frame_index: 3,
        grasp_rank: Some(0),
        success: true,
        outcome: "success".into(),
        detail: "closed on the handle".into(),
    };
    let click_msg = Clicks {
        task: "t".into(),
        scene: "s".into(),
        frame_index: 1,
        width: 4,
        height: 3,
        clicks: clicks(),
    };
    vec![
        (MessageKind::Frame, encode(&frame(8, 6))),
        (MessageKind::Mask, encode(&mask)),
        (MessageKind::Clicks, encode(&click_msg)),
        (MessageKind::Demonstration, encode(&demo)),
        (MessageKind::GraspSet, encode(&grasps)),
        (MessageKind::ExecutionResult, encode(&result)),
        (
            MessageKind::AdaptationStatus,
            encode(&AdaptationStatus::adapted(
                "cup_handle",
                5,
                100,
                Some(0.125),
                Some(3.5),
                456,
            )),
        ),
        (
            MessageKind::AdaptationStatus,
            encode(&AdaptationStatus::failed(
                "drill_grip",
                0,
                "no demonstrations",
                789,
            )),
        ),
    ]
}

#[test]
fn frame_round_trip_is_byte_exact() {
    let f = frame(64, 48);
    let back: Frame = decode(Buffer::from_vec(encode(&f))).unwrap();
    assert_eq!(back, f);
    assert_eq!(&back.rgb[..], &f.rgb[..]);
}

#[test]
fn segments_concatenate_to_the_stream() {
    let f = frame(32, 16);
    let joined: Vec<u8> = encode_segments(&f)
        .iter()
        .flat_map(|b| b.as_slice().to_vec())
        .collect();
    assert_eq!(joined, encode(&f));
}

#[test]
fn compressed_frames_decode_to_the_same_frame_in_fewer_bytes() {
    let f = frame(160, 120);
    let plain = encode(&f).len();
    for codec in [Compression::Lz4, Compression::Zstd] {
        let bytes: Vec<u8> = encode_segments_compressed(&f, codec)
            .iter()
            .flat_map(|b| b.as_slice().to_vec())
            .collect();
        assert!(
            bytes.len() * 2 < plain,
            "{codec:?}: {} of {plain} bytes",
            bytes.len()
        );
        let back: Frame = decode(Buffer::from_vec(bytes)).unwrap();
        assert_eq!(back, f, "{codec:?}");
    }
    assert_eq!(Compression::from_name("zstd"), Some(Compression::Zstd));
    assert!(
        Compression::ALL
            .iter()
            .all(|c| Compression::from_name(c.name()) == Some(*c))
    );
}

#[test]
fn every_kind_round_trips_and_declares_its_kind() {
    for (kind, bytes) in samples() {
        let batch = decode_batch(Buffer::from_vec(bytes.clone())).unwrap();
        assert_eq!(kind_of(&batch).unwrap(), kind);
        assert_eq!(batch.schema().fields(), kind.schema().fields());
        let again = encode_batch(&batch);
        assert_eq!(
            decode_batch(Buffer::from_vec(again)).unwrap(),
            batch,
            "{kind}"
        );
    }
    let mask_bytes = &samples()[1].1;
    let err = decode::<Frame>(Buffer::from_vec(mask_bytes.clone())).unwrap_err();
    assert!(matches!(err, DecodeError::WrongKind { .. }), "{err}");
}

#[test]
fn adaptation_status_round_trips_and_checks_its_state() {
    for status in [
        AdaptationStatus::adapting("cup_handle", 3, 1),
        AdaptationStatus::adapted("cup_handle", 3, 50, Some(0.2), None, 2),
        AdaptationStatus::failed("cup_handle", 3, "out of memory", 3),
    ] {
        let back: AdaptationStatus = decode(Buffer::from_vec(encode(&status))).unwrap();
        assert_eq!(back, status);
    }
    assert_eq!(
        MessageKind::from_name("adaptation_status"),
        Some(MessageKind::AdaptationStatus)
    );
    // A state outside the three is refused, naming the field.
    let schema = AdaptationStatus::schema();
    let mut columns = AdaptationStatus::adapting("t", 1, 1)
        .to_batch()
        .columns()
        .to_vec();
    columns[1] = std::sync::Arc::new(arrow_array::StringArray::from(vec!["done"]));
    let batch = arrow_array::RecordBatch::try_new(schema, columns).unwrap();
    let err = decode::<AdaptationStatus>(Buffer::from_vec(encode_batch(&batch))).unwrap_err();
    assert!(err.to_string().contains("state"), "{err}");
}

#[test]
fn inconsistent_sizes_are_rejected() {
    let mut f = frame(8, 6);
    f.width = 9;
    let err = decode::<Frame>(Buffer::from_vec(encode(&f))).unwrap_err();
    assert!(err.to_string().contains("rgb"), "{err}");
}

/// Decodes `bytes` as every kind; all that matters is that it returns.
fn decode_all(bytes: &[u8]) -> usize {
    let buf = || Buffer::from_vec(bytes.to_vec());
    [
        decode::<Frame>(buf()).is_ok(),
        decode::<Mask>(buf()).is_ok(),
        decode::<Clicks>(buf()).is_ok(),
        decode::<Demonstration>(buf()).is_ok(),
        decode::<GraspSet>(buf()).is_ok(),
        decode::<ExecutionResult>(buf()).is_ok(),
        decode::<AdaptationStatus>(buf()).is_ok(),
        Header::from_bytes(bytes).is_ok(),
    ]
    .into_iter()
    .filter(|ok| *ok)
    .count()
}

#[test]
fn truncated_flipped_and_random_bytes_never_panic() {
    let mut rng = StdRng::seed_from_u64(7);
    let mut tried = 0;
    for (_, bytes) in samples() {
        // Every prefix that cuts into the batch (sampled for the large frame); the last 8 bytes
        // are the end-of-stream marker, without which the batch is still whole.
        let step = (bytes.len() / 400).max(1);
        for n in (0..bytes.len() - 8).step_by(step) {
            assert_eq!(decode_all(&bytes[..n]), 0, "a {n}-byte prefix decoded");
            tried += 1;
        }
        // Random byte and bit corruptions: these may decode, but must not panic.
        for _ in 0..500 {
            let mut b = bytes.clone();
            for _ in 0..rng.random_range(1..8) {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
            decode_all(&b);
            tried += 1;
        }
    }
    for _ in 0..2000 {
        let len = rng.random_range(0..512);
        let b: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        assert_eq!(decode_all(&b), 0);
        tried += 1;
    }
    assert!(tried > 5000);
}

/// The streams pinned in `tests/wire/`: every sample, plus each optional column in the state
/// the samples do not have.
fn pinned_streams() -> Vec<(String, Vec<u8>)> {
    let mut names: std::collections::HashMap<MessageKind, usize> = Default::default();
    let mut out: Vec<(String, Vec<u8>)> = samples()
        .into_iter()
        .map(|(kind, bytes)| {
            let n = names.entry(kind).or_default();
            *n += 1;
            let name = match *n {
                1 => kind.to_string(),
                n => format!("{kind}_{n}"),
            };
            (name, bytes)
        })
        .collect();
    let other_options = |name: &str, bytes| (format!("{name}_other_options"), bytes);
    out.push(other_options(
        "mask",
        encode(&Mask {
            scene: "s".into(),
            frame_index: 0,
            task: None,
            width: 2,
            height: 1,
            mask: vec![255, 0],
            probability: None,
        }),
    ));
    out.push(other_options(
        "grasp_set",
        encode(&GraspSet {
            scene: "s".into(),
            frame_index: 0,
            task: Some("cup_handle".into()),
            grasps: vec![],
            tcp_in_base: vec![],
            reason: Some("no grasp area".into()),
        }),
    ));
    out.push(other_options(
        "execution_result",
        encode(&ExecutionResult {
            scene: "s".into(),
            frame_index: 0,
            grasp_rank: None,
            success: false,
            outcome: "refused".into(),
            detail: "no grasp".into(),
        }),
    ));
    out
}

/// The wire format does not move: each message encodes to the bytes recorded in `tests/wire/`
/// (Arrow IPC streams any Arrow reader opens). After an intended format change, rewrite them
/// with `GASFLOW_BLESS=1 cargo test -p gasflow-schemas --test messages`.
#[test]
fn encoded_bytes_are_the_recorded_streams() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/wire");
    let bless = std::env::var_os("GASFLOW_BLESS").is_some();
    for (name, bytes) in pinned_streams() {
        let path = dir.join(format!("{name}.arrows"));
        if bless {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(&path, &bytes).unwrap();
        }
        let recorded = std::fs::read(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (record it with GASFLOW_BLESS=1)", path.display()));
        assert!(
            recorded == bytes,
            "{name}: encoding differs from {}",
            path.display()
        );
    }
}
