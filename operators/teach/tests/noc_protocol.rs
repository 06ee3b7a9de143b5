//! The click protocol's placement and NoC arithmetic, on masks small enough to check by hand.

use gasflow_teach::Click;
use gasflow_teach::segmenter::noc::{GroundTruth, iou, next_click, run_sample, summarise};

/// Ground truth of `w x h` with the pixels of `object` set to 255.
fn truth(w: usize, h: usize, object: impl Fn(usize, usize) -> bool) -> GroundTruth {
    let data = (0..w * h)
        .map(|i| if object(i % w, i / w) { 255 } else { 0 })
        .collect();
    GroundTruth {
        width: w,
        height: h,
        data,
    }
}

#[test]
fn first_click_is_the_deepest_object_point() {
    // A 7x7 square at x 2..=8, y 3..=9: only its centre (5, 6) is 4 pixels from the outside.
    let t = truth(15, 12, |x, y| (2..=8).contains(&x) && (3..=9).contains(&y));
    let c = next_click(&[false; 15 * 12], &t, &[]).unwrap();
    assert_eq!(
        c,
        Click {
            x: 5,
            y: 6,
            positive: true
        }
    );
}

#[test]
fn the_image_border_counts_as_boundary() {
    // The whole 9x5 image is object: the deepest points are on the middle row, 3 from the
    // border; x = 2..=6 tie and the first in row-major order wins.
    let t = truth(9, 5, |_, _| true);
    let c = next_click(&[false; 45], &t, &[]).unwrap();
    assert_eq!(
        c,
        Click {
            x: 2,
            y: 2,
            positive: true
        }
    );
}

#[test]
fn a_larger_false_positive_gives_a_negative_click_in_its_middle() {
    // Object: 5x5 square at 1..=5; prediction: the object (except a 1-pixel miss) plus a 9x9
    // false-positive block at 10..=18, 2..=10 whose centre is (14, 6).
    let t = truth(20, 14, |x, y| (1..=5).contains(&x) && (1..=5).contains(&y));
    let pred: Vec<bool> = (0..20 * 14)
        .map(|i| {
            let (x, y) = (i % 20, i / 20);
            let object = (1..=5).contains(&x) && (1..=5).contains(&y) && !(x == 3 && y == 3);
            object || ((10..=18).contains(&x) && (2..=10).contains(&y))
        })
        .collect();
    let c = next_click(&pred, &t, &[]).unwrap();
    assert_eq!(
        c,
        Click {
            x: 14,
            y: 6,
            positive: false
        }
    );
}

#[test]
fn ignored_pixels_count_neither_in_iou_nor_for_clicks() {
    let mut t = truth(10, 10, |x, _| x < 5);
    // Mark column 4 as the ignored band.
    for y in 0..10 {
        t.data[y * 10 + 4] = 128;
    }
    let pred: Vec<bool> = (0..100).map(|i| i % 10 < 4).collect();
    assert_eq!(iou(&pred, &t), 1.0);
    assert_eq!(next_click(&pred, &t, &[]), None);
}

#[test]
fn noc_counts_clicks_until_the_target_and_caps_at_max() {
    let t = truth(12, 12, |x, y| (2..10).contains(&x) && (2..10).contains(&y));
    let perfect: Vec<f32> = t
        .data
        .iter()
        .map(|&v| if v == 255 { 1.0 } else { 0.0 })
        .collect();
    // A predictor that answers a perfect mask from the third click on: NoC = 3 at any target.
    let run = run_sample("third", &t, 20, 0.9, |clicks: &[Click]| {
        if clicks.len() >= 3 {
            perfect.clone()
        } else {
            vec![0.0; 144]
        }
    });
    assert_eq!(run.ious.len(), 3);
    assert_eq!(run.noc(0.9, 20), 3);
    assert_eq!(run.noc(0.85, 20), 3);
    // Clicks 2 and 3 are placed on pixels not clicked before.
    assert_ne!(run.clicks[0], run.clicks[1]);
    // A predictor that half-covers the object (IoU 0.5): never reaches 85 %, counts as max.
    let half: Vec<f32> = (0..144)
        .map(|i| {
            if t.data[i] == 255 && (i % 12) < 6 {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    let never = run_sample("never", &t, 5, 0.9, |_| half.clone());
    assert_eq!(never.ious.len(), 5);
    assert_eq!(never.noc(0.85, 5), 5);
    let s = summarise(&[run, never], 5);
    assert_eq!(s.noc90, (3.0 + 5.0) / 2.0);
    assert_eq!(s.failures90, 1);
}
