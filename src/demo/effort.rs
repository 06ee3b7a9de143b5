//! Teaching effort: the clicks (and compute seconds) a remote non-expert pays until the
//! learned grasp area is right on scenes it was not taught on. Per task, after the dataflow,
//! the demo's taught frames are taught again in this process in three ways, the
//! meta-checkpoint adapted after each demonstration and scored on the held-out frames:
//! - `fresh`: every demonstration from nothing (what the dataflow's teacher did);
//! - `review` (correct-and-teach): from the second on, the demonstration starts from the
//!   current model's prediction on the frame and the teacher clicks only its errors;
//! - `prior`: the teacher clicks from nothing, the prediction a prior of the click segmenter.

use std::time::Instant;

use gasflow_datasets::Progress;
use gasflow_fewshot::outlier::iou;
use gasflow_fewshot::{AdaptedModel, MetaModel};
use gasflow_teach::ProbabilityMap;
use gasflow_teach::simulated_operator::{Params, Start, teach_frame};
use image::{GrayImage, RgbImage};
use serde::Serialize;

/// The held-out mIoU the curves aim at.
pub const TARGET_MIOU: f64 = 0.8;

/// The teaching modes, in the report's order.
pub const MODES: [Mode; 3] = [Mode::Fresh, Mode::Review, Mode::Prior];

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    Fresh,
    Review,
    Prior,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Fresh => "fresh demonstrations",
            Mode::Review => "correct-and-teach",
            Mode::Prior => "prediction as prior",
        }
    }
}

/// The state after one more demonstration.
#[derive(Clone, Debug, Serialize)]
pub struct Point {
    pub demonstrations: usize,
    /// Clicks of all demonstrations so far.
    pub clicks: usize,
    /// Compute seconds so far: the click segmenter's answers and every adaptation.
    pub seconds: f64,
    /// Mean IoU on the held-out frames of the model adapted on the demonstrations so far.
    pub miou: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Curve {
    pub mode: Mode,
    pub points: Vec<Point>,
    /// The first point at [`TARGET_MIOU`] or above, else the best one (its index).
    pub until: usize,
    pub reached: bool,
}

impl Curve {
    fn new(mode: Mode, points: Vec<Point>) -> Self {
        let first = points.iter().position(|p| p.miou >= TARGET_MIOU);
        let best = points
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.miou.total_cmp(&b.1.miou).then(b.0.cmp(&a.0)))
            .map_or(0, |(i, _)| i);
        Self {
            mode,
            until: first.unwrap_or(best),
            reached: first.is_some(),
            points,
        }
    }

    /// The point the effort is read at (the first at the target, else the best).
    pub fn at(&self) -> Option<&Point> {
        self.points.get(self.until)
    }
}

/// A frame with its ground-truth grasp area.
pub struct Labelled {
    pub rgb: RgbImage,
    pub truth: GrayImage,
}

/// What the effort is measured with: the meta-model adapted after every demonstration, and
/// where each demonstration's end is reported.
pub struct Measure<'a> {
    pub meta: &'a MetaModel,
    pub progress: &'a dyn Progress,
}

/// The demonstrations [`curves`] teaches for `taught` frames (the first is shared).
pub fn demonstrations(taught: usize) -> u64 {
    (taught.min(1) + MODES.len() * taught.saturating_sub(1)) as u64
}

/// The three curves of one task: `taught` in the order they are taught, `held_out` scored.
/// The first demonstration is the same in every mode (there is no model yet): it is taught
/// and adapted on once.
pub fn curves(
    measure: &Measure,
    teacher: &Params,
    taught: &[Labelled],
    held_out: &[Labelled],
) -> anyhow::Result<Vec<Curve>> {
    let Some((first, rest)) = taught.split_first() else {
        return Ok(MODES.iter().map(|&m| Curve::new(m, Vec::new())).collect());
    };
    let mut after_first = Teaching::default();
    after_first.teach(measure, teacher, Mode::Fresh, first, held_out)?;
    let mut out = Vec::new();
    for mode in MODES {
        let mut t = after_first.clone();
        for frame in rest {
            t.teach(measure, teacher, mode, frame, held_out)?;
        }
        out.push(Curve::new(mode, t.points));
    }
    Ok(out)
}

/// A teaching in progress: the demonstrations so far, the model adapted on them, the curve.
#[derive(Clone, Default)]
struct Teaching {
    images: Vec<RgbImage>,
    masks: Vec<GrayImage>,
    clicks: usize,
    seconds: f64,
    model: Option<AdaptedModel>,
    points: Vec<Point>,
}

impl Teaching {
    /// One more demonstration on `frame`, taught as `mode` says; then adapts and scores.
    fn teach(
        &mut self,
        measure: &Measure,
        teacher: &Params,
        mode: Mode,
        frame: &Labelled,
        held_out: &[Labelled],
    ) -> anyhow::Result<()> {
        let (width, height) = frame.rgb.dimensions();
        // The current model's prediction on the frame about to be taught.
        let prediction = match (&self.model, mode) {
            (Some(m), Mode::Review | Mode::Prior) => {
                let clock = Instant::now();
                let p = m.predict_one(frame.rgb.clone(), true)?;
                self.seconds += clock.elapsed().as_secs_f64();
                Some(ProbabilityMap {
                    width,
                    height,
                    data: p.probability,
                })
            }
            _ => None,
        };
        let start = match (&prediction, mode) {
            (Some(p), Mode::Review) => Start::Review(p),
            (Some(p), Mode::Prior) => Start::Prior(p),
            _ => Start::Fresh,
        };
        let image = gasflow_teach::RgbImage::new(width, height, frame.rgb.as_raw().clone())?;
        let Some(t) = teach_frame(&image, frame.truth.as_raw(), teacher, start)? else {
            anyhow::bail!(
                "taught frame {} has no grasp area in its ground truth",
                self.points.len()
            );
        };
        self.clicks += t.clicks.len();
        self.seconds += t.seconds;
        self.images.push(frame.rgb.clone());
        self.masks.push(
            GrayImage::from_raw(width, height, t.mask)
                .expect("the teacher's mask has the frame's size"),
        );
        let clock = Instant::now();
        let adapted = measure.meta.adapt(&self.images, &self.masks)?;
        self.seconds += clock.elapsed().as_secs_f64();
        let mut sum = 0.0;
        for h in held_out {
            sum += iou(&adapted.predict_one(h.rgb.clone(), true)?.mask, &h.truth);
        }
        self.points.push(Point {
            demonstrations: self.images.len(),
            clicks: self.clicks,
            seconds: self.seconds,
            miou: sum / held_out.len().max(1) as f64,
        });
        self.model = Some(adapted);
        measure.progress.advance(1);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(miou: f64) -> Point {
        Point {
            demonstrations: 1,
            clicks: 1,
            seconds: 1.0,
            miou,
        }
    }

    #[test]
    fn the_effort_is_read_at_the_first_point_on_target_else_at_the_best() {
        let c = Curve::new(Mode::Fresh, [0.2, 0.85, 0.9].map(point).into());
        assert_eq!((c.until, c.reached), (1, true));
        let c = Curve::new(Mode::Fresh, [0.2, 0.5, 0.5, 0.3].map(point).into());
        assert_eq!(
            (c.until, c.reached),
            (1, false),
            "the earliest of equal bests"
        );
        let c = Curve::new(Mode::Fresh, Vec::new());
        assert!(c.at().is_none());
    }
}
