//! Click segmentation without learned weights.
//!
//! Per image (once): Lab colours, SLIC superpixels, the region adjacency graph with GrabCut
//! contrast weights. Per click:
//! 1. Geodesic distances on the region graph (edge length = Lab distance of the region means plus
//!    a constant per hop) from the positive clicks, and from the negative clicks and the image
//!    border (the border as a weak negative seed, with a start offset).
//! 2. The geodesic partition seeds two GMM colour models (object, background); then a few
//!    GrabCut rounds: graph cut of the regions with colour + geodesic (+ optional prior) unaries,
//!    contrast-weighted smoothness, the clicked regions as hard constraints and geodesic star
//!    convexity (every object region is object only if its predecessor on the shortest path to a
//!    positive click is), and the models refitted from the cut.
//! 3. A pixel-level graph cut in a thin band around the region boundary and around the clicks
//!    fixes what superpixels cannot express.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use serde::{Deserialize, Serialize};

use super::colour_model::ColourModel;
use super::lab::image_to_lab;
use super::max_flow::FlowGraph;
use super::raster::{Mask, ProbabilityMap, RgbImage};
use super::region_graph::{FORWARD, RegionGraph, colour_distance2, contrast_beta};
use super::slic::slic;
use crate::TeachError;

/// One click: pixel coordinates (x to the right, y down, from the top-left pixel) and its sign.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Click {
    pub x: u32,
    pub y: u32,
    /// `true`: this pixel is on the object; `false`: it is background.
    pub positive: bool,
}

/// The same click as the `demonstration` message carries it.
impl From<Click> for gasflow_schemas::Click {
    fn from(c: Click) -> Self {
        Self {
            x: c.x,
            y: c.y,
            positive: c.positive,
        }
    }
}

/// The tunable constants of the segmenter. Defaults are the values measured best on the GrabCut
/// benchmark (see the crate README).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegmenterConfig {
    /// Target number of SLIC superpixels.
    pub superpixels: usize,
    /// SLIC compactness (Lab units; 10 in the SLIC paper).
    pub compactness: f32,
    pub slic_iterations: usize,
    /// Components per GMM colour model (5 in GrabCut).
    pub gmm_components: usize,
    /// Colour samples per region used to score and fit the colour models.
    pub samples_per_region: usize,
    /// Weight of the colour term, per pixel.
    pub colour_weight: f64,
    /// Smoothness weight (GrabCut uses gamma = 50; 20 measured best here with region-level cuts).
    pub smoothness: f64,
    /// GrabCut rounds (fit models, cut) per click.
    pub rounds: usize,
    /// Weight of the geodesic term, per pixel.
    pub geodesic_weight: f64,
    /// Geodesic length added per region hop, Lab units.
    pub geodesic_hop: f32,
    /// Geodesic start distance of the image border as a background seed (Lab units);
    /// negative disables the border seed.
    pub border_offset: f32,
    /// Enforce geodesic star convexity around the positive clicks.
    pub star_convexity: bool,
    /// Weight of the prior mask term, per pixel.
    pub prior_weight: f64,
    /// Half-width in pixels of the band along the region boundary that is re-cut per pixel;
    /// 0 disables the refinement.
    pub refine_band: usize,
    /// Radius in pixels of the disk around a click fixed to its label in the refinement.
    pub click_radius: u32,
    /// Smoothness weight of the pixel refinement.
    pub refine_smoothness: f64,
}

impl Default for SegmenterConfig {
    fn default() -> Self {
        Self {
            superpixels: 2000,
            compactness: 10.0,
            slic_iterations: 10,
            gmm_components: 5,
            samples_per_region: 16,
            colour_weight: 1.0,
            smoothness: 20.0,
            rounds: 3,
            geodesic_weight: 1.0,
            geodesic_hop: 2.0,
            border_offset: 10.0,
            star_convexity: true,
            prior_weight: 2.0,
            refine_band: 3,
            click_radius: 3,
            refine_smoothness: 20.0,
        }
    }
}

impl SegmenterConfig {
    /// The comparison baseline of the benchmark: GrabCut's energy (smoothness 50) cut on the same
    /// superpixels and band, the models seeded by the geodesic partition of the clicks, but no
    /// border seed, no geodesic term and no star convexity.
    pub fn graph_cut_baseline() -> Self {
        Self {
            border_offset: -1.0,
            geodesic_weight: 0.0,
            star_convexity: false,
            smoothness: 50.0,
            refine_smoothness: 50.0,
            ..Self::default()
        }
    }
}

/// A segmentation: the binary mask and a per-pixel object probability. The two agree at the
/// protocol's threshold: `probability > 0.49` exactly where the mask is set.
#[derive(Clone, Debug, PartialEq)]
pub struct Segmentation {
    pub mask: Mask,
    pub probability: ProbabilityMap,
}

impl Segmentation {
    pub fn empty(width: u32, height: u32) -> Self {
        Self {
            mask: Mask::empty(width, height),
            probability: ProbabilityMap {
                width,
                height,
                data: vec![0.0; width as usize * height as usize],
            },
        }
    }
}

/// Everything about one image that does not depend on the clicks: computed once per image.
#[derive(Clone, Debug)]
pub struct ImageIndex {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
    graph: RegionGraph,
    /// Evenly spaced sample colours of each region: `sample_colours[sample_start[r]..sample_start[r + 1]]`.
    sample_start: Vec<usize>,
    sample_colours: Vec<[f32; 3]>,
    config: SegmenterConfig,
}

const HARD: f64 = 1e12;

impl ImageIndex {
    pub fn new(image: &RgbImage, config: &SegmenterConfig) -> Result<Self, TeachError> {
        image.validate()?;
        let (width, height) = (image.width as usize, image.height as usize);
        let lab = image_to_lab(&image.data);
        let sp = slic(
            &lab,
            width,
            height,
            config.superpixels,
            config.compactness,
            config.slic_iterations,
        );
        let beta = contrast_beta(&image.data, width, height);
        let graph = RegionGraph::build(&sp, &image.data, &lab, beta);
        let mut sample_start = vec![0usize];
        let mut sample_colours = Vec::new();
        for r in 0..graph.count {
            let px = graph.region_pixels(r);
            let k = config.samples_per_region.max(1).min(px.len());
            let step = px.len() as f64 / k.max(1) as f64;
            for i in 0..k {
                let p = px[((i as f64 + 0.5) * step) as usize] as usize;
                sample_colours.push([
                    image.data[p * 3] as f32,
                    image.data[p * 3 + 1] as f32,
                    image.data[p * 3 + 2] as f32,
                ]);
            }
            sample_start.push(sample_colours.len());
        }
        Ok(Self {
            width,
            height,
            rgb: image.data.clone(),
            graph,
            sample_start,
            sample_colours,
            config: config.clone(),
        })
    }

    pub fn width(&self) -> u32 {
        self.width as u32
    }

    pub fn height(&self) -> u32 {
        self.height as u32
    }

    pub fn config(&self) -> &SegmenterConfig {
        &self.config
    }

    /// Number of superpixels.
    pub fn regions(&self) -> usize {
        self.graph.count
    }

    /// Checks that a click lies on the image.
    pub fn check_click(&self, click: &Click) -> Result<(), TeachError> {
        if click.x as usize >= self.width || click.y as usize >= self.height {
            return Err(TeachError::ClickOutside {
                x: click.x,
                y: click.y,
                width: self.width as u32,
                height: self.height as u32,
            });
        }
        Ok(())
    }

    fn rgb_at(&self, p: usize) -> [f32; 3] {
        [
            self.rgb[p * 3] as f32,
            self.rgb[p * 3 + 1] as f32,
            self.rgb[p * 3 + 2] as f32,
        ]
    }

    /// Sample colours of region `r`.
    fn samples(&self, r: usize) -> &[[f32; 3]] {
        &self.sample_colours[self.sample_start[r]..self.sample_start[r + 1]]
    }

    /// Segments with the given clicks (clicks outside the image are ignored) and optional
    /// prior object probability (same size as the image).
    pub fn segment(&self, clicks: &[Click], prior: Option<&ProbabilityMap>) -> Segmentation {
        let clicks: Vec<Click> = clicks
            .iter()
            .copied()
            .filter(|c| self.check_click(c).is_ok())
            .collect();
        let prior =
            prior.filter(|p| p.width as usize == self.width && p.height as usize == self.height);
        let g = &self.graph;
        let n = g.count;
        let cfg = &self.config;
        if !clicks.iter().any(|c| c.positive) && prior.is_none() {
            return Segmentation::empty(self.width as u32, self.height as u32);
        }

        // Hard region constraints; a region clicked both ways gets none (the pixel refinement
        // sorts it out).
        let mut pos = vec![false; n];
        let mut neg = vec![false; n];
        for c in &clicks {
            let r = g.labels[c.y as usize * self.width + c.x as usize] as usize;
            if c.positive {
                pos[r] = true
            } else {
                neg[r] = true
            }
        }
        let hard_pos: Vec<bool> = (0..n).map(|r| pos[r] && !neg[r]).collect();
        let hard_neg: Vec<bool> = (0..n).map(|r| neg[r] && !pos[r]).collect();

        let pos_sources: Vec<(usize, f32)> = (0..n).filter(|&r| pos[r]).map(|r| (r, 0.0)).collect();
        let mut neg_sources: Vec<(usize, f32)> =
            (0..n).filter(|&r| hard_neg[r]).map(|r| (r, 0.0)).collect();
        if cfg.border_offset >= 0.0 {
            neg_sources.extend(
                (0..n)
                    .filter(|&r| g.border_pixels[r] > 0 && !pos[r] && !neg[r])
                    .map(|r| (r, cfg.border_offset)),
            );
        }
        let (d_pos, pred) = self.geodesic(&pos_sources);
        let (d_neg, _) = self.geodesic(&neg_sources);
        let geo_fg: Vec<f64> = (0..n)
            .map(|r| {
                let (a, b) = (d_pos[r] as f64, d_neg[r] as f64);
                match (a.is_finite(), b.is_finite()) {
                    (true, true) if a + b > 0.0 => b / (a + b),
                    (true, true) => 0.5,
                    (true, false) => 1.0,
                    (false, true) => 0.0,
                    (false, false) => 0.5,
                }
            })
            .collect();
        let prior_fg: Option<Vec<f64>> = prior.map(|p| {
            (0..n)
                .map(|r| {
                    let px = g.region_pixels(r);
                    px.iter().map(|&i| p.data[i as usize] as f64).sum::<f64>()
                        / px.len().max(1) as f64
                })
                .collect()
        });

        let mut label: Vec<bool> = (0..n)
            .map(|r| {
                if hard_pos[r] {
                    true
                } else if hard_neg[r] {
                    false
                } else if let Some(p) = &prior_fg {
                    if pos_sources.is_empty() {
                        p[r] > 0.5
                    } else {
                        geo_fg[r] > 0.5 || p[r] > 0.5
                    }
                } else {
                    geo_fg[r] > 0.5
                }
            })
            .collect();
        let use_geo = !pos_sources.is_empty();

        let mut fg_model = ColourModel::fit(&[], 1);
        let mut bg_model = ColourModel::fit(&[], 1);
        let mut margin = vec![0.0f64; n];
        for _ in 0..cfg.rounds.max(1) {
            let (fg_s, bg_s) = self.split_samples(&label);
            fg_model = ColourModel::fit(&fg_s, cfg.gmm_components);
            bg_model = ColourModel::fit(&bg_s, cfg.gmm_components);
            let mut flow = FlowGraph::new(n);
            for r in 0..n {
                let size = g.size(r) as f64;
                let mut cost_fg = 0.0;
                let mut cost_bg = 0.0;
                let mut k = 0usize;
                for &z in self.samples(r) {
                    cost_fg += fg_model.cost(z);
                    cost_bg += bg_model.cost(z);
                    k += 1;
                }
                let scale = cfg.colour_weight * size / k.max(1) as f64;
                cost_fg *= scale;
                cost_bg *= scale;
                if use_geo {
                    let q = geo_fg[r];
                    cost_fg += cfg.geodesic_weight * size * -(q + 0.05).ln();
                    cost_bg += cfg.geodesic_weight * size * -(1.05 - q).ln();
                }
                if let Some(p) = &prior_fg {
                    cost_fg += cfg.prior_weight * size * -(p[r] + 0.05).ln();
                    cost_bg += cfg.prior_weight * size * -(1.05 - p[r]).ln();
                }
                margin[r] = (cost_bg - cost_fg) / size.max(1.0);
                if hard_pos[r] {
                    cost_bg = HARD;
                } else if hard_neg[r] {
                    cost_fg = HARD;
                }
                flow.add_terminal(r, cost_bg, cost_fg);
                for nb in &g.neighbours[r] {
                    if (nb.region as usize) > r {
                        let w = cfg.smoothness * nb.contrast as f64;
                        flow.add_edge(r, nb.region as usize, w, w);
                    }
                }
                if let (true, Some(p)) = (cfg.star_convexity && use_geo, pred[r]) {
                    // Object here forces object at the predecessor: geodesic star convexity.
                    flow.add_edge(r, p, HARD, 0.0);
                }
            }
            label = flow.min_cut();
        }

        let mut pixel_label: Vec<bool> = g.labels.iter().map(|&r| label[r as usize]).collect();
        if cfg.refine_band > 0 {
            pixel_label = self.refine(&pixel_label, &clicks, &fg_model, &bg_model);
        }
        let mut mask = Mask::empty(self.width as u32, self.height as u32);
        let mut probability = vec![0.0f32; self.width * self.height];
        for (i, &fg) in pixel_label.iter().enumerate() {
            let m = margin[g.labels[i] as usize];
            let confidence = (2.0 / (1.0 + (-m).exp()) - 1.0).abs() as f32;
            if fg {
                mask.data[i] = 255;
                probability[i] = 0.5 + 0.5 * confidence;
            } else {
                probability[i] = 0.49 * (1.0 - confidence);
            }
        }
        Segmentation {
            mask,
            probability: ProbabilityMap {
                width: self.width as u32,
                height: self.height as u32,
                data: probability,
            },
        }
    }

    fn split_samples(&self, label: &[bool]) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let (mut fg, mut bg) = (Vec::new(), Vec::new());
        for (r, &l) in label.iter().enumerate() {
            let target = if l { &mut fg } else { &mut bg };
            target.extend_from_slice(self.samples(r));
        }
        (fg, bg)
    }

    /// Dijkstra on the region graph; returns distances and the predecessor of every region on
    /// its shortest path (None for sources and unreachable regions).
    fn geodesic(&self, sources: &[(usize, f32)]) -> (Vec<f32>, Vec<Option<usize>>) {
        let g = &self.graph;
        let mut dist = vec![f32::INFINITY; g.count];
        let mut pred = vec![None; g.count];
        let mut heap = BinaryHeap::new();
        for &(r, d) in sources {
            if d < dist[r] {
                dist[r] = d;
                heap.push(State(d, r));
            }
        }
        while let Some(State(d, r)) = heap.pop() {
            if d > dist[r] {
                continue;
            }
            for nb in &g.neighbours[r] {
                let s = nb.region as usize;
                let nd = d + nb.lab_distance + self.config.geodesic_hop;
                if nd < dist[s] {
                    dist[s] = nd;
                    pred[s] = Some(r);
                    heap.push(State(nd, s));
                }
            }
        }
        (dist, pred)
    }

    /// Pixel-level graph cut in a band of `refine_band` pixels around the boundary of `coarse`
    /// and around the clicks; pixels outside the band keep their label and act as terminals.
    fn refine(
        &self,
        coarse: &[bool],
        clicks: &[Click],
        fg: &ColourModel,
        bg: &ColourModel,
    ) -> Vec<bool> {
        let (w, h) = (self.width, self.height);
        let cfg = &self.config;
        let b = cfg.refine_band as isize;
        // Boundary pixels, then a square dilation by the band half-width (separable).
        let mut row = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let p = y * w + x;
                let edge = (x + 1 < w && coarse[p] != coarse[p + 1])
                    || (y + 1 < h && coarse[p] != coarse[p + w]);
                if edge {
                    for xx in (x as isize - b).max(0)..=(x as isize + 1 + b).min(w as isize - 1) {
                        row[y * w + xx as usize] = true;
                    }
                    if y + 1 < h && coarse[p] != coarse[p + w] {
                        row[(y + 1) * w + x] = true;
                    }
                }
            }
        }
        let mut band = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                if row[y * w + x] {
                    for yy in (y as isize - b).max(0)..=(y as isize + b).min(h as isize - 1) {
                        band[yy as usize * w + x] = true;
                    }
                }
            }
        }
        // Click disks: hard labels, later clicks win.
        let mut fixed: Vec<Option<bool>> = vec![None; w * h];
        let r = cfg.click_radius as isize;
        for c in clicks {
            for dy in -r..=r {
                for dx in -r..=r {
                    if dx * dx + dy * dy > r * r {
                        continue;
                    }
                    let (x, y) = (c.x as isize + dx, c.y as isize + dy);
                    if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
                        continue;
                    }
                    let p = y as usize * w + x as usize;
                    fixed[p] = Some(c.positive);
                    band[p] = true;
                }
            }
        }
        let mut node = vec![usize::MAX; w * h];
        let mut members = Vec::new();
        for p in 0..w * h {
            if band[p] {
                node[p] = members.len();
                members.push(p);
            }
        }
        if members.is_empty() {
            return coarse.to_vec();
        }
        let mut to_source = vec![0.0f64; members.len()];
        let mut to_sink = vec![0.0f64; members.len()];
        let mut flow = FlowGraph::new(members.len());
        let beta = self.graph.beta;
        for (i, &p) in members.iter().enumerate() {
            let z = self.rgb_at(p);
            to_sink[i] += cfg.colour_weight * fg.cost(z);
            to_source[i] += cfg.colour_weight * bg.cost(z);
            match fixed[p] {
                Some(true) => to_source[i] += HARD,
                Some(false) => to_sink[i] += HARD,
                None => {}
            }
            let (x, y) = ((p % w) as isize, (p / w) as isize);
            for &(dx, dy, len) in &FORWARD {
                for (sx, sy) in [(dx, dy), (-dx, -dy)] {
                    let (nx, ny) = (x + sx, y + sy);
                    if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                        continue;
                    }
                    let q = ny as usize * w + nx as usize;
                    let weight = cfg.refine_smoothness
                        * (-beta * colour_distance2(&self.rgb, p, q)).exp() as f64
                        / len as f64;
                    if band[q] {
                        // Each band pair once, from the forward offset.
                        if (sx, sy) == (dx, dy) {
                            flow.add_edge(i, node[q], weight, weight);
                        }
                    } else if coarse[q] {
                        to_source[i] += weight;
                    } else {
                        to_sink[i] += weight;
                    }
                }
            }
        }
        for i in 0..members.len() {
            flow.add_terminal(i, to_source[i], to_sink[i]);
        }
        let cut = flow.min_cut();
        let mut out = coarse.to_vec();
        for (i, &p) in members.iter().enumerate() {
            out[p] = cut[i];
        }
        out
    }
}

#[derive(PartialEq)]
struct State(f32, usize);
impl Eq for State {}
impl Ord for State {
    fn cmp(&self, other: &Self) -> Ordering {
        other.0.total_cmp(&self.0).then(self.1.cmp(&other.1))
    }
}
impl PartialOrd for State {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
