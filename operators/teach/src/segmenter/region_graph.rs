//! The region adjacency graph of a superpixel image: per-region colour statistics and, per pair
//! of touching regions, the summed GrabCut contrast weight of the pixel pairs across their boundary.

use super::slic::Superpixels;

/// One neighbour of a region.
#[derive(Clone, Copy, Debug)]
pub struct Neighbour {
    pub region: u32,
    /// Sum over 8-connected pixel pairs across the shared boundary of exp(-beta |dz|^2) / dist.
    pub contrast: f32,
    /// Distance between the two regions' mean Lab colours.
    pub lab_distance: f32,
}

#[derive(Clone, Debug)]
pub struct RegionGraph {
    pub width: usize,
    pub height: usize,
    pub count: usize,
    /// Region of every pixel.
    pub labels: Vec<u32>,
    /// Pixels of region `r`: `pixels[start[r]..start[r + 1]]`.
    pub start: Vec<usize>,
    pub pixels: Vec<u32>,
    pub mean_lab: Vec<[f32; 3]>,
    /// Number of pixels on the image border.
    pub border_pixels: Vec<u32>,
    pub neighbours: Vec<Vec<Neighbour>>,
    /// GrabCut's beta: 1 / (2 <|z_p - z_q|^2>) over 8-connected pixel pairs, RGB units.
    pub beta: f32,
}

/// The 4 forward offsets of 8-connectivity and their lengths.
pub const FORWARD: [(isize, isize, f32); 4] = [
    (1, 0, 1.0),
    (0, 1, 1.0),
    (1, 1, std::f32::consts::SQRT_2),
    (-1, 1, std::f32::consts::SQRT_2),
];

/// GrabCut's beta for an RGB image.
pub fn contrast_beta(rgb: &[u8], width: usize, height: usize) -> f32 {
    let mut sum = 0.0f64;
    let mut pairs = 0u64;
    for y in 0..height {
        for x in 0..width {
            for &(dx, dy, _) in &FORWARD {
                let (nx, ny) = (x as isize + dx, y as isize + dy);
                if nx < 0 || nx >= width as isize || ny >= height as isize {
                    continue;
                }
                sum +=
                    colour_distance2(rgb, y * width + x, ny as usize * width + nx as usize) as f64;
                pairs += 1;
            }
        }
    }
    let mean = if pairs > 0 { sum / pairs as f64 } else { 0.0 };
    if mean > 0.0 {
        (1.0 / (2.0 * mean)) as f32
    } else {
        0.0
    }
}

pub fn colour_distance2(rgb: &[u8], p: usize, q: usize) -> f32 {
    let (a, b) = (&rgb[p * 3..p * 3 + 3], &rgb[q * 3..q * 3 + 3]);
    (0..3).map(|c| (a[c] as f32 - b[c] as f32).powi(2)).sum()
}

impl RegionGraph {
    pub fn build(sp: &Superpixels, rgb: &[u8], lab: &[[f32; 3]], beta: f32) -> Self {
        let (width, height, count) = (sp.width, sp.height, sp.count);
        let mut size = vec![0usize; count];
        for &l in &sp.labels {
            size[l as usize] += 1;
        }
        let mut start = vec![0usize; count + 1];
        for r in 0..count {
            start[r + 1] = start[r] + size[r];
        }
        let mut fill = start.clone();
        let mut pixels = vec![0u32; sp.labels.len()];
        let mut mean = vec![[0.0f64; 3]; count];
        let mut border_pixels = vec![0u32; count];
        for (i, &l) in sp.labels.iter().enumerate() {
            let l = l as usize;
            pixels[fill[l]] = i as u32;
            fill[l] += 1;
            for c in 0..3 {
                mean[l][c] += lab[i][c] as f64;
            }
            let (x, y) = (i % width, i / width);
            if x == 0 || y == 0 || x + 1 == width || y + 1 == height {
                border_pixels[l] += 1;
            }
        }
        let mean_lab: Vec<[f32; 3]> = mean
            .iter()
            .zip(&size)
            .map(|(m, &n)| {
                let n = n.max(1) as f64;
                [(m[0] / n) as f32, (m[1] / n) as f32, (m[2] / n) as f32]
            })
            .collect();

        let mut pair_weight: std::collections::HashMap<(u32, u32), f32> =
            std::collections::HashMap::new();
        for y in 0..height {
            for x in 0..width {
                let p = y * width + x;
                let a = sp.labels[p];
                for &(dx, dy, len) in &FORWARD {
                    let (nx, ny) = (x as isize + dx, y as isize + dy);
                    if nx < 0 || nx >= width as isize || ny >= height as isize {
                        continue;
                    }
                    let q = ny as usize * width + nx as usize;
                    let b = sp.labels[q];
                    if a == b {
                        continue;
                    }
                    let w = (-beta * colour_distance2(rgb, p, q)).exp() / len;
                    *pair_weight.entry((a.min(b), a.max(b))).or_insert(0.0) += w;
                }
            }
        }
        let mut neighbours = vec![Vec::new(); count];
        let mut keys: Vec<_> = pair_weight.into_iter().collect();
        keys.sort_by_key(|&((a, b), _)| (a, b));
        for ((a, b), contrast) in keys {
            let (ma, mb) = (mean_lab[a as usize], mean_lab[b as usize]);
            let lab_distance =
                ((ma[0] - mb[0]).powi(2) + (ma[1] - mb[1]).powi(2) + (ma[2] - mb[2]).powi(2))
                    .sqrt();
            neighbours[a as usize].push(Neighbour {
                region: b,
                contrast,
                lab_distance,
            });
            neighbours[b as usize].push(Neighbour {
                region: a,
                contrast,
                lab_distance,
            });
        }
        Self {
            width,
            height,
            count,
            labels: sp.labels.clone(),
            start,
            pixels,
            mean_lab,
            border_pixels,
            neighbours,
            beta,
        }
    }

    pub fn region_pixels(&self, r: usize) -> &[u32] {
        &self.pixels[self.start[r]..self.start[r + 1]]
    }

    pub fn size(&self, r: usize) -> usize {
        self.start[r + 1] - self.start[r]
    }
}
