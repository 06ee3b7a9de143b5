//! Gaussian mixture colour models (as in GrabCut: 5 full-covariance components in RGB), fitted
//! by k-means then one hard-EM step; they score how well a colour fits object or background.

/// A Gaussian mixture over RGB in [0, 255]^3.
#[derive(Clone, Debug)]
pub struct ColourModel {
    components: Vec<Component>,
}

#[derive(Clone, Debug)]
struct Component {
    mean: [f64; 3],
    /// Inverse covariance, row-major.
    inverse: [f64; 9],
    /// ln(weight) - 0.5 ln det(covariance) - 1.5 ln(2 pi).
    log_norm: f64,
}

/// Added to every covariance diagonal (RGB units squared), so a flat patch still gives a
/// proper Gaussian.
const REGULARISATION: f64 = 16.0;

/// Most mixture components.
pub const MAX_COMPONENTS: usize = 16;

/// Most samples used to fit one model.
const MAX_FIT_SAMPLES: usize = 4000;

impl ColourModel {
    /// Fits `k` components to `samples`; with no samples, a broad model over the whole cube.
    pub fn fit(samples: &[[f32; 3]], k: usize) -> Self {
        if samples.is_empty() {
            return Self::broad();
        }
        // Fitting on an even subsample keeps a refit per click cheap.
        let subsample: Vec<[f32; 3]>;
        let samples = if samples.len() > MAX_FIT_SAMPLES {
            let step = samples.len() as f64 / MAX_FIT_SAMPLES as f64;
            subsample = (0..MAX_FIT_SAMPLES)
                .map(|i| samples[(i as f64 * step) as usize])
                .collect();
            &subsample[..]
        } else {
            samples
        };
        let k = k.clamp(1, samples.len()).min(MAX_COMPONENTS);
        // Deterministic k-means++-like seeding: farthest-point from the first sample.
        let mut means: Vec<[f64; 3]> = vec![to64(samples[0])];
        let mut nearest = vec![f64::INFINITY; samples.len()];
        while means.len() < k {
            let last = *means.last().unwrap();
            let mut best = (0usize, -1.0);
            for (i, s) in samples.iter().enumerate() {
                nearest[i] = nearest[i].min(dist2(to64(*s), last));
                if nearest[i] > best.1 {
                    best = (i, nearest[i]);
                }
            }
            if best.1 <= 0.0 {
                break;
            }
            means.push(to64(samples[best.0]));
        }
        let mut assign = vec![0usize; samples.len()];
        for _ in 0..6 {
            for (i, s) in samples.iter().enumerate() {
                let s = to64(*s);
                assign[i] = (0..means.len())
                    .min_by(|&a, &b| dist2(s, means[a]).total_cmp(&dist2(s, means[b])))
                    .unwrap();
            }
            let mut sums = vec![[0.0f64; 4]; means.len()];
            for (i, s) in samples.iter().enumerate() {
                let a = &mut sums[assign[i]];
                a[0] += s[0] as f64;
                a[1] += s[1] as f64;
                a[2] += s[2] as f64;
                a[3] += 1.0;
            }
            for (m, a) in means.iter_mut().zip(&sums) {
                if a[3] > 0.0 {
                    *m = [a[0] / a[3], a[1] / a[3], a[2] / a[3]];
                }
            }
        }
        let mut model = Self::from_assignment(samples, &assign, means.len());
        // One hard-EM step: reassign to the most likely component and refit.
        for (i, s) in samples.iter().enumerate() {
            assign[i] = model.best_component(*s);
        }
        model = Self::from_assignment(samples, &assign, means.len());
        model
    }

    fn broad() -> Self {
        let var = 80.0f64 * 80.0;
        let inverse = [
            1.0 / var,
            0.0,
            0.0,
            0.0,
            1.0 / var,
            0.0,
            0.0,
            0.0,
            1.0 / var,
        ];
        let log_norm = -0.5 * (var * var * var).ln() - 1.5 * (2.0 * std::f64::consts::PI).ln();
        Self {
            components: vec![Component {
                mean: [127.5; 3],
                inverse,
                log_norm,
            }],
        }
    }

    fn from_assignment(samples: &[[f32; 3]], assign: &[usize], k: usize) -> Self {
        let mut acc = vec![[0.0f64; 10]; k]; // sum x(3), sum xx^T (6), count
        for (s, &a) in samples.iter().zip(assign) {
            let x = to64(*s);
            let c = &mut acc[a];
            c[0] += x[0];
            c[1] += x[1];
            c[2] += x[2];
            c[3] += x[0] * x[0];
            c[4] += x[0] * x[1];
            c[5] += x[0] * x[2];
            c[6] += x[1] * x[1];
            c[7] += x[1] * x[2];
            c[8] += x[2] * x[2];
            c[9] += 1.0;
        }
        let total = samples.len() as f64;
        let mut components = Vec::new();
        for c in acc.iter().filter(|c| c[9] > 0.0) {
            let n = c[9];
            let m = [c[0] / n, c[1] / n, c[2] / n];
            let cov = [
                c[3] / n - m[0] * m[0] + REGULARISATION,
                c[4] / n - m[0] * m[1],
                c[5] / n - m[0] * m[2],
                c[6] / n - m[1] * m[1] + REGULARISATION,
                c[7] / n - m[1] * m[2],
                c[8] / n - m[2] * m[2] + REGULARISATION,
            ];
            let (inverse, det) = invert_symmetric(cov);
            let log_norm = (n / total).ln()
                - 0.5 * det.max(1e-12).ln()
                - 1.5 * (2.0 * std::f64::consts::PI).ln();
            components.push(Component {
                mean: m,
                inverse,
                log_norm,
            });
        }
        if components.is_empty() {
            return Self::broad();
        }
        Self { components }
    }

    fn component_log(&self, c: &Component, x: [f32; 3]) -> f64 {
        let d = [
            x[0] as f64 - c.mean[0],
            x[1] as f64 - c.mean[1],
            x[2] as f64 - c.mean[2],
        ];
        let i = &c.inverse;
        let q = d[0] * (i[0] * d[0] + i[1] * d[1] + i[2] * d[2])
            + d[1] * (i[3] * d[0] + i[4] * d[1] + i[5] * d[2])
            + d[2] * (i[6] * d[0] + i[7] * d[1] + i[8] * d[2]);
        c.log_norm - 0.5 * q
    }

    fn best_component(&self, x: [f32; 3]) -> usize {
        (0..self.components.len())
            .max_by(|&a, &b| {
                self.component_log(&self.components[a], x)
                    .total_cmp(&self.component_log(&self.components[b], x))
            })
            .unwrap()
    }

    /// -ln p(x), in nats.
    pub fn cost(&self, x: [f32; 3]) -> f64 {
        let mut logs = [0.0f64; MAX_COMPONENTS];
        let k = self.components.len();
        for (l, c) in logs.iter_mut().zip(&self.components) {
            *l = self.component_log(c, x);
        }
        let max = logs[..k].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let sum: f64 = logs[..k].iter().map(|l| (l - max).exp()).sum();
        -(max + sum.ln())
    }
}

fn to64(x: [f32; 3]) -> [f64; 3] {
    [x[0] as f64, x[1] as f64, x[2] as f64]
}

fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

/// Inverse and determinant of the symmetric 3x3 matrix given by its upper triangle
/// (xx, xy, xz, yy, yz, zz).
fn invert_symmetric(c: [f64; 6]) -> ([f64; 9], f64) {
    let (a, b, cc, d, e, f) = (c[0], c[1], c[2], c[3], c[4], c[5]);
    let m00 = d * f - e * e;
    let m01 = cc * e - b * f;
    let m02 = b * e - cc * d;
    let m11 = a * f - cc * cc;
    let m12 = b * cc - a * e;
    let m22 = a * d - b * b;
    let det = a * m00 + b * m01 + cc * m02;
    let inv = 1.0 / det.max(1e-12);
    (
        [
            m00 * inv,
            m01 * inv,
            m02 * inv,
            m01 * inv,
            m11 * inv,
            m12 * inv,
            m02 * inv,
            m12 * inv,
            m22 * inv,
        ],
        det,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn red_samples_prefer_red() {
        let reds: Vec<[f32; 3]> = (0..50)
            .map(|i| [200.0 + (i % 10) as f32, 20.0, 30.0 + (i % 5) as f32])
            .collect();
        let blues: Vec<[f32; 3]> = (0..50)
            .map(|i| [10.0, 40.0 + (i % 7) as f32, 220.0])
            .collect();
        let (r, b) = (ColourModel::fit(&reds, 5), ColourModel::fit(&blues, 5));
        let x = [205.0, 22.0, 31.0];
        assert!(r.cost(x) < b.cost(x));
        assert!(ColourModel::fit(&[], 5).cost(x).is_finite());
    }
}
