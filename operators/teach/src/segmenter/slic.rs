//! SLIC superpixels (Achanta et al., TPAMI 2012): k-means in (L, a, b, x, y) restricted to a
//! 2S x 2S window around each centre, then connectivity enforcement so that every label is one
//! 4-connected region.

/// Superpixel labels of an image.
#[derive(Clone, Debug)]
pub struct Superpixels {
    pub width: usize,
    pub height: usize,
    /// Region index of every pixel, row-major, in `0..count`.
    pub labels: Vec<u32>,
    pub count: usize,
}

/// SLIC of a Lab image into about `target` regions; `compactness` weighs space against colour
/// (10 is the paper's default for Lab in [0, 100]).
pub fn slic(
    lab: &[[f32; 3]],
    width: usize,
    height: usize,
    target: usize,
    compactness: f32,
    iterations: usize,
) -> Superpixels {
    let n = width * height;
    assert_eq!(lab.len(), n);
    let target = target.clamp(1, n);
    let step = ((n as f32 / target as f32).sqrt()).max(1.0);
    let s = step.round().max(1.0) as usize;

    // Grid centres, moved to the lowest gradient in their 3x3 neighbourhood so none sits on an edge.
    let gradient = |x: usize, y: usize| -> f32 {
        let at = |x: usize, y: usize| lab[y * width + x];
        let (x0, x1) = (x.saturating_sub(1), (x + 1).min(width - 1));
        let (y0, y1) = (y.saturating_sub(1), (y + 1).min(height - 1));
        let d = |a: [f32; 3], b: [f32; 3]| {
            (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
        };
        d(at(x1, y), at(x0, y)) + d(at(x, y1), at(x, y0))
    };
    let mut centres: Vec<[f32; 5]> = Vec::new();
    let mut y = s / 2;
    while y < height {
        let mut x = s / 2;
        while x < width {
            let (mut bx, mut by, mut bg) = (x, y, f32::INFINITY);
            for yy in y.saturating_sub(1)..=(y + 1).min(height - 1) {
                for xx in x.saturating_sub(1)..=(x + 1).min(width - 1) {
                    let g = gradient(xx, yy);
                    if g < bg {
                        (bx, by, bg) = (xx, yy, g);
                    }
                }
            }
            let c = lab[by * width + bx];
            centres.push([c[0], c[1], c[2], bx as f32, by as f32]);
            x += s;
        }
        y += s;
    }
    if centres.is_empty() {
        let c = lab[0];
        centres.push([c[0], c[1], c[2], 0.0, 0.0]);
    }

    let mut labels = vec![u32::MAX; n];
    let mut dist = vec![f32::INFINITY; n];
    let spatial = (compactness / s as f32).powi(2);
    let window = s as isize;
    for _ in 0..iterations {
        dist.fill(f32::INFINITY);
        for (k, c) in centres.iter().enumerate() {
            let (cx, cy) = (c[3].round() as isize, c[4].round() as isize);
            let x0 = (cx - window).max(0) as usize;
            let x1 = ((cx + window) as usize).min(width - 1);
            let y0 = (cy - window).max(0) as usize;
            let y1 = ((cy + window) as usize).min(height - 1);
            for yy in y0..=y1 {
                let dy = yy as f32 - c[4];
                let row = yy * width;
                for xx in x0..=x1 {
                    let p = lab[row + xx];
                    let dx = xx as f32 - c[3];
                    let d = (p[0] - c[0]).powi(2)
                        + (p[1] - c[1]).powi(2)
                        + (p[2] - c[2]).powi(2)
                        + (dx * dx + dy * dy) * spatial;
                    if d < dist[row + xx] {
                        dist[row + xx] = d;
                        labels[row + xx] = k as u32;
                    }
                }
            }
        }
        let mut sums = vec![[0.0f64; 6]; centres.len()];
        for (i, &l) in labels.iter().enumerate() {
            if l == u32::MAX {
                continue;
            }
            let p = lab[i];
            let acc = &mut sums[l as usize];
            acc[0] += p[0] as f64;
            acc[1] += p[1] as f64;
            acc[2] += p[2] as f64;
            acc[3] += (i % width) as f64;
            acc[4] += (i / width) as f64;
            acc[5] += 1.0;
        }
        for (c, acc) in centres.iter_mut().zip(&sums) {
            if acc[5] > 0.0 {
                for j in 0..5 {
                    c[j] = (acc[j] / acc[5]) as f32;
                }
            }
        }
    }
    // Pixels no window reached (only possible on tiny images) join centre 0.
    for l in labels.iter_mut() {
        if *l == u32::MAX {
            *l = 0;
        }
    }
    enforce_connectivity(&labels, width, height, (s * s / 4).max(1))
}

/// Relabels so every region is 4-connected; pieces under `min_size` pixels join the region
/// met just before them in scan order.
fn enforce_connectivity(
    labels: &[u32],
    width: usize,
    height: usize,
    min_size: usize,
) -> Superpixels {
    let n = width * height;
    let mut out = vec![u32::MAX; n];
    let mut next = 0u32;
    let mut stack = Vec::new();
    let mut members = Vec::new();
    for start in 0..n {
        if out[start] != u32::MAX {
            continue;
        }
        let original = labels[start];
        // A region already numbered next to this piece, for merging a small piece into it.
        let (sx, sy) = (start % width, start / width);
        let mut adjacent = None;
        if sx > 0 && out[start - 1] != u32::MAX {
            adjacent = Some(out[start - 1]);
        } else if sy > 0 && out[start - width] != u32::MAX {
            adjacent = Some(out[start - width]);
        }
        members.clear();
        stack.push(start);
        out[start] = next;
        while let Some(p) = stack.pop() {
            members.push(p);
            let (x, y) = (p % width, p / width);
            let mut visit = |q: usize| {
                if out[q] == u32::MAX && labels[q] == original {
                    out[q] = next;
                    stack.push(q);
                }
            };
            if x > 0 {
                visit(p - 1);
            }
            if x + 1 < width {
                visit(p + 1);
            }
            if y > 0 {
                visit(p - width);
            }
            if y + 1 < height {
                visit(p + width);
            }
        }
        match adjacent {
            Some(a) if members.len() < min_size => {
                for &p in &members {
                    out[p] = a;
                }
            }
            _ => next += 1,
        }
    }
    Superpixels {
        width,
        height,
        labels: out,
        count: next as usize,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_are_connected_and_follow_a_colour_edge() {
        let (w, h) = (60, 40);
        let lab: Vec<[f32; 3]> = (0..w * h)
            .map(|i| {
                if i % w < 30 {
                    [20.0, 0.0, 0.0]
                } else {
                    [80.0, 0.0, 0.0]
                }
            })
            .collect();
        let sp = slic(&lab, w, h, 24, 10.0, 10);
        assert!(sp.count >= 12 && sp.count <= 48, "{} regions", sp.count);
        // No region straddles the edge at x = 30.
        for y in 0..h {
            assert_ne!(sp.labels[y * w + 29], sp.labels[y * w + 30]);
        }
        // Every label is one 4-connected piece: flood fill each and compare sizes.
        let mut sizes = vec![0usize; sp.count];
        for &l in &sp.labels {
            sizes[l as usize] += 1;
        }
        for l in 0..sp.count as u32 {
            let start = sp.labels.iter().position(|&v| v == l).unwrap();
            let mut seen = vec![false; w * h];
            let mut stack = vec![start];
            seen[start] = true;
            let mut count = 0;
            while let Some(p) = stack.pop() {
                count += 1;
                let (x, y) = (p % w, p / w);
                for (nx, ny) in [
                    (x.wrapping_sub(1), y),
                    (x + 1, y),
                    (x, y.wrapping_sub(1)),
                    (x, y + 1),
                ] {
                    if nx < w && ny < h && !seen[ny * w + nx] && sp.labels[ny * w + nx] == l {
                        seen[ny * w + nx] = true;
                        stack.push(ny * w + nx);
                    }
                }
            }
            assert_eq!(count, sizes[l as usize]);
        }
    }
}
