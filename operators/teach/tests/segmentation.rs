//! Behaviour of the click segmenter on generated images.

use gasflow_teach::{Click, ClickSession, Mask, ProbabilityMap, RgbImage, SegmenterConfig};

/// A deterministic pseudo-random texture value in 0..range.
fn noise(x: u32, y: u32, seed: u32, range: u32) -> u32 {
    let mut h = x.wrapping_mul(374_761_393)
        ^ y.wrapping_mul(668_265_263)
        ^ seed.wrapping_mul(2_246_822_519);
    h = (h ^ (h >> 13)).wrapping_mul(1_274_126_177);
    (h ^ (h >> 16)) % range
}

/// A textured, multi-coloured background (stripes of greens and blues plus noise) with shapes
/// painted by `paint(x, y) -> Some(rgb)`.
fn scene(w: u32, h: u32, paint: impl Fn(u32, u32) -> Option<[u8; 3]>) -> RgbImage {
    let mut data = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            let rgb = paint(x, y)
                .map(|c| {
                    let n = noise(x, y, 7, 20) as i32 - 10;
                    c.map(|v| (v as i32 + n).clamp(0, 255) as u8)
                })
                .unwrap_or_else(|| {
                    let stripe = (x / 24 + y / 32) % 3;
                    let base: [i32; 3] = match stripe {
                        0 => [60, 140, 70],
                        1 => [50, 90, 150],
                        _ => [150, 150, 130],
                    };
                    let n = noise(x, y, 3, 50) as i32 - 25;
                    base.map(|v| (v + n).clamp(0, 255) as u8)
                });
            data.extend_from_slice(&rgb);
        }
    }
    RgbImage::new(w, h, data).unwrap()
}

fn disc(cx: f32, cy: f32, r: f32) -> impl Fn(u32, u32) -> bool {
    move |x, y| (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) <= r * r
}

fn iou(mask: &Mask, truth: impl Fn(u32, u32) -> bool) -> f64 {
    let (mut i, mut u) = (0u64, 0u64);
    for y in 0..mask.height {
        for x in 0..mask.width {
            let (m, t) = (mask.get(x, y), truth(x, y));
            i += (m && t) as u64;
            u += (m || t) as u64;
        }
    }
    i as f64 / u.max(1) as f64
}

fn area_where(mask: &Mask, region: impl Fn(u32, u32) -> bool) -> (usize, usize) {
    let (mut on, mut all) = (0, 0);
    for y in 0..mask.height {
        for x in 0..mask.width {
            if region(x, y) {
                all += 1;
                on += mask.get(x, y) as usize;
            }
        }
    }
    (on, all)
}

#[test]
fn one_click_segments_a_disc_on_a_textured_background() {
    let inside = disc(150.0, 110.0, 55.0);
    let image = scene(320, 240, |x, y| inside(x, y).then_some([210, 40, 40]));
    let mut session = ClickSession::new(&image, &SegmenterConfig::default()).unwrap();
    let seg = session
        .add_click(Click {
            x: 150,
            y: 110,
            positive: true,
        })
        .unwrap();
    let v = iou(&seg.mask, &inside);
    assert!(v > 0.9, "IoU after one click {v}");
    // The probability agrees with the mask at the protocol's threshold.
    assert_eq!(seg.probability.threshold(0.49), seg.mask);
}

#[test]
fn a_second_positive_click_adds_a_second_object() {
    let a = disc(90.0, 120.0, 40.0);
    let b = disc(230.0, 120.0, 40.0);
    let image = scene(320, 240, |x, y| {
        (a(x, y) || b(x, y)).then_some([220, 200, 40])
    });
    let mut session = ClickSession::new(&image, &SegmenterConfig::default()).unwrap();
    session
        .add_click(Click {
            x: 90,
            y: 120,
            positive: true,
        })
        .unwrap();
    let seg = session
        .add_click(Click {
            x: 230,
            y: 120,
            positive: true,
        })
        .unwrap();
    let v = iou(&seg.mask, |x, y| a(x, y) || b(x, y));
    assert!(v > 0.9, "IoU after two clicks {v}");
}

#[test]
fn a_negative_click_removes_a_region_and_undo_restores_the_mask() {
    // A red disc with a red bar attached: one positive click takes both, a negative click on the
    // bar removes it.
    let d = disc(120.0, 120.0, 50.0);
    let bar = |x: u32, y: u32| (170..290).contains(&x) && (105..135).contains(&y);
    let image = scene(320, 240, |x, y| {
        if d(x, y) {
            Some([200, 40, 50])
        } else if bar(x, y) {
            Some([190, 50, 60])
        } else {
            None
        }
    });
    let mut session = ClickSession::new(&image, &SegmenterConfig::default()).unwrap();
    let first = session
        .add_click(Click {
            x: 120,
            y: 120,
            positive: true,
        })
        .unwrap()
        .clone();
    let (bar_on, bar_all) = area_where(&first.mask, bar);
    assert!(
        bar_on * 2 > bar_all,
        "the bar is not in the first mask ({bar_on}/{bar_all}), the test shows nothing"
    );

    let second = session
        .add_click(Click {
            x: 250,
            y: 120,
            positive: false,
        })
        .unwrap()
        .clone();
    let (bar_on, bar_all) = area_where(&second.mask, bar);
    assert!(
        bar_on * 5 < bar_all,
        "bar still {bar_on}/{bar_all} after a negative click"
    );
    let (disc_on, disc_all) = area_where(&second.mask, &d);
    assert!(
        disc_on * 10 > disc_all * 9,
        "disc lost: {disc_on}/{disc_all}"
    );

    assert!(session.undo());
    assert_eq!(session.segmentation(), &first);
    assert_eq!(session.clicks().len(), 1);
    assert!(session.redo());
    assert_eq!(session.segmentation(), &second);
    assert!(!session.redo());
    session.reset();
    assert_eq!(session.segmentation().mask.area(), 0);
    assert!(!session.undo());
}

#[test]
fn a_prior_mask_is_the_segmentation_before_any_click() {
    let inside = disc(160.0, 120.0, 50.0);
    let image = scene(320, 240, |x, y| inside(x, y).then_some([40, 40, 200]));
    let prior: Vec<f32> = (0..240u32)
        .flat_map(|y| (0..320u32).map(move |x| (x, y)))
        .map(|(x, y)| if inside(x, y) { 0.9 } else { 0.1 })
        .collect();
    let mut session = ClickSession::new(&image, &SegmenterConfig::default()).unwrap();
    let seg = session
        .set_prior(Some(ProbabilityMap::new(320, 240, prior).unwrap()))
        .unwrap();
    assert!(iou(&seg.mask, &inside) > 0.9);
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    assert!(RgbImage::new(4, 4, vec![0; 10]).is_err());
    assert!(RgbImage::new(0, 4, vec![]).is_err());
    let image = scene(40, 30, |_, _| None);
    let mut session = ClickSession::new(&image, &SegmenterConfig::default()).unwrap();
    assert!(
        session
            .add_click(Click {
                x: 40,
                y: 0,
                positive: true
            })
            .is_err()
    );
    assert!(session.clicks().is_empty());
    assert!(ProbabilityMap::new(2, 1, vec![0.5, 1.5]).is_err());
    assert!(
        session
            .set_prior(Some(ProbabilityMap::new(2, 1, vec![0.5, 0.5]).unwrap()))
            .is_err()
    );
    // A 1x1 image still segments.
    let tiny = RgbImage::new(1, 1, vec![1, 2, 3]).unwrap();
    let mut s = ClickSession::new(&tiny, &SegmenterConfig::default()).unwrap();
    assert_eq!(
        s.add_click(Click {
            x: 0,
            y: 0,
            positive: true
        })
        .unwrap()
        .mask
        .area(),
        1
    );
}

#[test]
fn a_click_at_640x480_answers_within_200_ms_of_one_core() {
    // CPU time of this thread, so other processes on the machine do not count.
    let inside = disc(320.0, 240.0, 120.0);
    let image = scene(640, 480, |x, y| inside(x, y).then_some([200, 120, 30]));
    let mut session = ClickSession::new(&image, &SegmenterConfig::default()).unwrap();
    for click in [
        Click {
            x: 320,
            y: 240,
            positive: true,
        },
        Click {
            x: 30,
            y: 30,
            positive: false,
        },
        Click {
            x: 400,
            y: 300,
            positive: true,
        },
    ] {
        let start = gasflow_teach::segmenter::noc::thread_cpu_seconds();
        session.add_click(click).unwrap();
        let cpu = gasflow_teach::segmenter::noc::thread_cpu_seconds() - start;
        assert!(cpu < 0.2, "click took {cpu:.3} s of CPU");
    }
    assert!(iou(&session.segmentation().mask, &inside) > 0.9);
}
