//! Exact Euclidean distance transform (Felzenszwalb and Huttenlocher, "Distance Transforms of
//! Sampled Functions", 2012): two passes of the 1-D lower envelope of parabolas.

/// For every pixel with `inside[i] == true`, its Euclidean distance in pixels to the nearest
/// pixel that is not inside, where the ring of pixels just outside the image counts as not
/// inside (the "padded by one pixel" of the click protocol). Pixels not inside get 0.
pub fn distance_to_outside(inside: &[bool], width: usize, height: usize) -> Vec<f32> {
    assert_eq!(inside.len(), width * height);
    let (pw, ph) = (width + 2, height + 2);
    const FAR: f64 = 1e20;
    let mut grid = vec![0.0f64; pw * ph];
    for y in 0..height {
        for x in 0..width {
            if inside[y * width + x] {
                grid[(y + 1) * pw + x + 1] = FAR;
            }
        }
    }
    let mut line = vec![0.0f64; pw.max(ph)];
    let mut out = vec![0.0f64; pw.max(ph)];
    let mut v = vec![0usize; pw.max(ph)];
    let mut z = vec![0.0f64; pw.max(ph) + 1];
    for x in 0..pw {
        for y in 0..ph {
            line[y] = grid[y * pw + x];
        }
        squared_1d(&line[..ph], &mut out[..ph], &mut v, &mut z);
        for y in 0..ph {
            grid[y * pw + x] = out[y];
        }
    }
    for y in 0..ph {
        line[..pw].copy_from_slice(&grid[y * pw..(y + 1) * pw]);
        squared_1d(&line[..pw], &mut out[..pw], &mut v, &mut z);
        grid[y * pw..(y + 1) * pw].copy_from_slice(&out[..pw]);
    }
    let mut result = vec![0.0f32; width * height];
    for y in 0..height {
        for x in 0..width {
            result[y * width + x] = grid[(y + 1) * pw + x + 1].sqrt() as f32;
        }
    }
    result
}

/// 1-D squared distance transform of `f` (0 at sources, huge elsewhere) into `d`.
fn squared_1d(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        let fq = f[q] + (q * q) as f64;
        loop {
            let p = v[k];
            let s = (fq - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0 and the new parabola dominates everywhere.
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
            } else {
                k += 1;
                v[k] = q;
                z[k] = s;
                z[k + 1] = f64::INFINITY;
            }
            break;
        }
    }
    k = 0;
    for (q, dq) in d.iter_mut().enumerate().take(n) {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        let dx = q as f64 - p as f64;
        *dq = dx * dx + f[p];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(inside: &[bool], w: usize, h: usize) -> Vec<f32> {
        let mut out = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                if !inside[y * w + x] {
                    continue;
                }
                let mut best = f64::INFINITY;
                for yy in -1..=h as i64 {
                    for xx in -1..=w as i64 {
                        let outside = xx < 0
                            || yy < 0
                            || xx >= w as i64
                            || yy >= h as i64
                            || !inside[yy as usize * w + xx as usize];
                        if outside {
                            let d = ((xx - x as i64).pow(2) + (yy - y as i64).pow(2)) as f64;
                            best = best.min(d);
                        }
                    }
                }
                out[y * w + x] = best.sqrt() as f32;
            }
        }
        out
    }

    #[test]
    fn matches_brute_force() {
        let (w, h) = (23, 17);
        let mut state = 12345u32;
        let inside: Vec<bool> = (0..w * h)
            .map(|_| {
                state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
                !(state >> 16).is_multiple_of(7)
            })
            .collect();
        let fast = distance_to_outside(&inside, w, h);
        let slow = brute(&inside, w, h);
        for (a, b) in fast.iter().zip(&slow) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
    }

    #[test]
    fn full_square_counts_the_border_as_outside() {
        let d = distance_to_outside(&[true; 25], 5, 5);
        assert_eq!(d[2 * 5 + 2], 3.0);
        assert_eq!(d[0], 1.0);
    }
}
