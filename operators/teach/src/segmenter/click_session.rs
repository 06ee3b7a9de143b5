//! One image being segmented click by click: the per-image precomputation is done once, every
//! click re-solves from the full click list (so the result never depends on the click history's
//! timing), and undo / redo restore the exact earlier segmentations.

use super::click_segmenter::{Click, ImageIndex, Segmentation, SegmenterConfig};
use super::raster::{ProbabilityMap, RgbImage};
use crate::TeachError;

pub struct ClickSession {
    index: ImageIndex,
    prior: Option<ProbabilityMap>,
    clicks: Vec<Click>,
    /// `history[i]` is the segmentation after the first `i` clicks.
    history: Vec<Segmentation>,
    /// Undone clicks with their segmentations, most recently undone last.
    redo: Vec<(Click, Segmentation)>,
}

impl ClickSession {
    /// Precomputes superpixels and the region graph of `image` (about 0.1 s at 640x480).
    pub fn new(image: &RgbImage, config: &SegmenterConfig) -> Result<Self, TeachError> {
        let index = ImageIndex::new(image, config)?;
        let empty = Segmentation::empty(index.width(), index.height());
        Ok(Self {
            index,
            prior: None,
            clicks: Vec::new(),
            history: vec![empty],
            redo: Vec::new(),
        })
    }

    /// Sets (or clears) a prior object probability, e.g. the current prediction of the task's
    /// model; this restarts the session (clicks and redo are dropped) and the prior alone becomes
    /// the segmentation before the first click.
    pub fn set_prior(
        &mut self,
        prior: Option<ProbabilityMap>,
    ) -> Result<&Segmentation, TeachError> {
        if let Some(p) = &prior {
            if p.width != self.index.width() || p.height != self.index.height() {
                return Err(TeachError::SizeMismatch {
                    width: self.index.width(),
                    height: self.index.height(),
                    mask_width: p.width,
                    mask_height: p.height,
                });
            }
            ProbabilityMap::new(p.width, p.height, p.data.clone())?;
        }
        self.prior = prior;
        self.reset();
        Ok(self.segmentation())
    }

    /// Adds a click and returns the new segmentation. Clears the redo stack.
    pub fn add_click(&mut self, click: Click) -> Result<&Segmentation, TeachError> {
        self.index.check_click(&click)?;
        self.clicks.push(click);
        self.redo.clear();
        let seg = self.index.segment(&self.clicks, self.prior.as_ref());
        self.history.push(seg);
        Ok(self.segmentation())
    }

    /// Removes the last click; returns false when there was none.
    pub fn undo(&mut self) -> bool {
        match self.clicks.pop() {
            None => false,
            Some(c) => {
                let seg = self.history.pop().expect("one segmentation per click");
                self.redo.push((c, seg));
                true
            }
        }
    }

    /// Re-applies the last undone click; returns false when there was none.
    pub fn redo(&mut self) -> bool {
        match self.redo.pop() {
            None => false,
            Some((c, seg)) => {
                self.clicks.push(c);
                self.history.push(seg);
                true
            }
        }
    }

    /// Drops every click (the prior stays).
    pub fn reset(&mut self) {
        self.clicks.clear();
        self.redo.clear();
        let first = if self.prior.is_some() {
            self.index.segment(&[], self.prior.as_ref())
        } else {
            Segmentation::empty(self.index.width(), self.index.height())
        };
        self.history = vec![first];
    }

    /// The current segmentation.
    pub fn segmentation(&self) -> &Segmentation {
        self.history.last().expect("history is never empty")
    }

    pub fn clicks(&self) -> &[Click] {
        &self.clicks
    }

    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty()
    }

    pub fn index(&self) -> &ImageIndex {
        &self.index
    }
}
