//! The standard click protocol (f-BRS / RITM) and its NoC metrics, as the click-segmentation
//! literature reports them on the GrabCut set (`operators/teach/README.md` has the figures).
//!
//! Ground truth: 255 object, 0 background, 128 ignored (neither in IoU nor chosen for a click).
//! The first click is positive at the point deepest inside the object; every next click is at the
//! point deepest inside the errors (false negatives give a positive click, false positives a
//! negative one), by an exact Euclidean distance transform of the error masks padded by one pixel
//! (so the image border counts as boundary); a tie between the two goes to the negative click and
//! among equal depths the first pixel in row-major order wins, as in RITM's clicker. The prediction
//! is `probability > 0.49`; a sample stops when its IoU reaches the target, after at most
//! `max_clicks` clicks, and a sample that never reaches it counts as `max_clicks`.

use serde::Serialize;

use super::click_segmenter::Click;
use super::distance_transform::distance_to_outside;

/// Ground-truth value of the ignored band.
pub const IGNORE: u8 = 128;
/// The protocol's probability threshold.
pub const THRESHOLD: f32 = 0.49;

/// Ground truth: width, height and one byte per pixel (255 object, 0 background, 128 ignore).
#[derive(Clone, Debug)]
pub struct GroundTruth {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl GroundTruth {
    fn object(&self, i: usize) -> bool {
        self.data[i] > IGNORE
    }

    fn ignored(&self, i: usize) -> bool {
        self.data[i] == IGNORE
    }
}

/// IoU of `prediction` (true = object) against the ground truth, ignored pixels left out.
/// An empty union gives 1.
pub fn iou(prediction: &[bool], truth: &GroundTruth) -> f64 {
    let (mut inter, mut union) = (0u64, 0u64);
    for (i, &p) in prediction.iter().enumerate() {
        if truth.ignored(i) {
            continue;
        }
        let t = truth.object(i);
        inter += (p && t) as u64;
        union += (p || t) as u64;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// The protocol's next click for `prediction`, never on an already clicked pixel; None when there
/// is no error left outside clicked pixels.
pub fn next_click(prediction: &[bool], truth: &GroundTruth, clicked: &[Click]) -> Option<Click> {
    let n = truth.width * truth.height;
    let fn_mask: Vec<bool> = (0..n)
        .map(|i| !truth.ignored(i) && truth.object(i) && !prediction[i])
        .collect();
    let fp_mask: Vec<bool> = (0..n)
        .map(|i| !truth.ignored(i) && !truth.object(i) && prediction[i])
        .collect();
    let mut fn_dt = distance_to_outside(&fn_mask, truth.width, truth.height);
    let mut fp_dt = distance_to_outside(&fp_mask, truth.width, truth.height);
    for c in clicked {
        let i = c.y as usize * truth.width + c.x as usize;
        fn_dt[i] = 0.0;
        fp_dt[i] = 0.0;
    }
    let argmax = |d: &[f32]| -> (usize, f32) {
        let mut best = (0usize, 0.0f32);
        for (i, &v) in d.iter().enumerate() {
            if v > best.1 {
                best = (i, v);
            }
        }
        best
    };
    let (fi, fd) = argmax(&fn_dt);
    let (pi, pd) = argmax(&fp_dt);
    if fd <= 0.0 && pd <= 0.0 {
        return None;
    }
    let positive = fd > pd;
    let i = if positive { fi } else { pi };
    Some(Click {
        x: (i % truth.width) as u32,
        y: (i / truth.width) as u32,
        positive,
    })
}

/// What one sample did under the protocol.
#[derive(Clone, Debug, Serialize)]
pub struct SampleRun {
    pub name: String,
    /// IoU after each click.
    pub ious: Vec<f64>,
    /// Image size in pixels.
    pub pixels: usize,
    /// Wall-clock seconds each click took to answer (segmentation only, not click placement).
    pub click_seconds: Vec<f64>,
    /// CPU seconds of the answering thread per click: the one-core cost, unaffected by other
    /// processes competing for the machine.
    pub click_cpu_seconds: Vec<f64>,
    /// Seconds of per-image precomputation.
    pub setup_seconds: f64,
    pub clicks: Vec<Click>,
}

impl SampleRun {
    /// Number of clicks to reach `target` IoU, `max_clicks` if never.
    pub fn noc(&self, target: f64, max_clicks: usize) -> usize {
        self.ious
            .iter()
            .position(|&v| v >= target)
            .map_or(max_clicks, |i| (i + 1).min(max_clicks))
    }
}

/// Runs the protocol on one sample: `predict(clicks)` returns the object probability of every
/// pixel for the clicks so far. Stops at `stop_iou` or `max_clicks`.
pub fn run_sample<F>(
    name: &str,
    truth: &GroundTruth,
    max_clicks: usize,
    stop_iou: f64,
    predict: F,
) -> SampleRun
where
    F: FnMut(&[Click]) -> Vec<f32>,
{
    let empty = vec![false; truth.width * truth.height];
    run_sample_from(name, truth, empty, max_clicks, stop_iou, predict)
}

/// [`run_sample`] from a segmentation already there (`start`, one flag per pixel, e.g. a
/// model's prediction in review mode): the first click goes into its largest error. Call it
/// only when `start` is below `stop_iou`.
pub fn run_sample_from<F>(
    name: &str,
    truth: &GroundTruth,
    start: Vec<bool>,
    max_clicks: usize,
    stop_iou: f64,
    mut predict: F,
) -> SampleRun
where
    F: FnMut(&[Click]) -> Vec<f32>,
{
    let n = truth.width * truth.height;
    assert_eq!(
        start.len(),
        n,
        "the start segmentation has the truth's size"
    );
    let mut prediction = start;
    let mut clicks = Vec::new();
    let mut ious = Vec::new();
    let mut click_seconds = Vec::new();
    let mut click_cpu_seconds = Vec::new();
    for _ in 0..max_clicks {
        let Some(click) = next_click(&prediction, truth, &clicks) else {
            break;
        };
        clicks.push(click);
        let start = std::time::Instant::now();
        let cpu_start = thread_cpu_seconds();
        let probability = predict(&clicks);
        click_cpu_seconds.push(thread_cpu_seconds() - cpu_start);
        click_seconds.push(start.elapsed().as_secs_f64());
        prediction = probability.iter().map(|&p| p > THRESHOLD).collect();
        let v = iou(&prediction, truth);
        ious.push(v);
        if v >= stop_iou {
            break;
        }
    }
    SampleRun {
        name: name.to_string(),
        ious,
        pixels: n,
        click_seconds,
        click_cpu_seconds,
        setup_seconds: 0.0,
        clicks,
    }
}

/// CPU time consumed by the calling thread, in seconds (0 where the platform has no such clock).
pub fn thread_cpu_seconds() -> f64 {
    #[cfg(unix)]
    {
        let mut t = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime only writes the timespec we pass.
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
        if rc == 0 {
            return t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9;
        }
    }
    0.0
}

/// 640 x 480: the frame size the latency requirement is stated for.
pub const VGA_PIXELS: usize = 640 * 480;

/// Aggregate metrics of a set of runs.
#[derive(Clone, Debug, Serialize)]
pub struct NocSummary {
    pub samples: usize,
    pub max_clicks: usize,
    pub noc85: f64,
    pub noc90: f64,
    /// Samples that did not reach 90 % IoU within `max_clicks`.
    pub failures90: usize,
    /// Mean wall-clock seconds per click over every click of every sample.
    pub seconds_per_click: f64,
    /// Mean CPU seconds (answering thread) per click.
    pub cpu_seconds_per_click: f64,
    /// Slowest single click, CPU seconds.
    pub max_cpu_seconds_per_click: f64,
    /// Mean CPU seconds per click over the images of at least 640 x 480 pixels (None if none).
    pub cpu_seconds_per_click_vga: Option<f64>,
    /// Slowest click on those images, CPU seconds.
    pub max_cpu_seconds_per_click_vga: Option<f64>,
    /// Mean per-image precomputation, seconds.
    pub setup_seconds: f64,
    /// Mean IoU after 5 clicks (the last IoU for samples that stopped earlier).
    pub miou_at_5: f64,
}

pub fn summarise(runs: &[SampleRun], max_clicks: usize) -> NocSummary {
    let k = runs.len().max(1) as f64;
    let clicks: Vec<f64> = runs
        .iter()
        .flat_map(|r| r.click_seconds.iter().copied())
        .collect();
    let cpu: Vec<f64> = runs
        .iter()
        .flat_map(|r| r.click_cpu_seconds.iter().copied())
        .collect();
    let vga: Vec<f64> = runs
        .iter()
        .filter(|r| r.pixels >= VGA_PIXELS)
        .flat_map(|r| r.click_cpu_seconds.iter().copied())
        .collect();
    NocSummary {
        samples: runs.len(),
        max_clicks,
        noc85: runs
            .iter()
            .map(|r| r.noc(0.85, max_clicks) as f64)
            .sum::<f64>()
            / k,
        noc90: runs
            .iter()
            .map(|r| r.noc(0.90, max_clicks) as f64)
            .sum::<f64>()
            / k,
        failures90: runs
            .iter()
            .filter(|r| !r.ious.iter().any(|&v| v >= 0.90))
            .count(),
        seconds_per_click: clicks.iter().sum::<f64>() / clicks.len().max(1) as f64,
        cpu_seconds_per_click: cpu.iter().sum::<f64>() / cpu.len().max(1) as f64,
        max_cpu_seconds_per_click: cpu.iter().copied().fold(0.0, f64::max),
        cpu_seconds_per_click_vga: (!vga.is_empty())
            .then(|| vga.iter().sum::<f64>() / vga.len() as f64),
        max_cpu_seconds_per_click_vga: (!vga.is_empty())
            .then(|| vga.iter().copied().fold(0.0, f64::max)),
        setup_seconds: runs.iter().map(|r| r.setup_seconds).sum::<f64>() / k,
        miou_at_5: runs
            .iter()
            .map(|r| r.ious.get(4).or(r.ious.last()).copied().unwrap_or(0.0))
            .sum::<f64>()
            / k,
    }
}
