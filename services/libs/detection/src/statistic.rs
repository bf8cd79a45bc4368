//! Detection statistics beyond the paper's (MODEL.md 6 and issue 7): the choice of
//! [`Statistic`], the per-observer decision [`Rule`] it leads to, the two-sided CUSUM, the
//! run-length theory that sets its thresholds, and the robust residual statistics a
//! calibration records.
//!
//! - `paper`: m_{j,k} = moving mean of |r_j| over M samples, alarm when m > TH_j with
//!   TH_j = max(med + kappa c_MAD MAD, TH_min) (MODEL.md 6). Bit-identical to before.
//! - `signed-mean`: m_{j,k} = moving mean of r_j itself; alarm when
//!   |m - med(m)| > kappa c_MAD MAD(m). A fault moves r_j along one sign (W_j is chosen so
//!   that W_j C E_f(:, j) > 0), and the mean of r carries it without the noise floor that
//!   E|r| adds, so a much smaller shift clears the threshold.
//! - `cusum`: z_{j,k} = (r_{j,k} - med(r_j)) / s_j with s_j the robust spread of r_j
//!   (c_MAD MAD, widened by the long-run variance when r_j is autocorrelated), and for
//!   each drift k_i a two-sided CUSUM g+ = max(0, g+ + z - k_i), g- = max(0, g- - z - k_i);
//!   the observer is above threshold when any g exceeds its h_i. h_i follows from
//!   Siegmund's approximation of the in-control average run length (ARL0) so that the
//!   whole OR'ed set has the configured ARL0 per observer. It is only white-noise theory
//!   when r_j is white: use the whitening poles of [`fit_whitening_pole`].
//!
//! Persistence and clear apply to every statistic alike (L consecutive samples above to
//! raise, `clear_after_samples` below to clear). The CUSUM sums are capped at
//! [`CUSUM_CAP`] h_i, so that after a fault goes away a sum falls back below h_i within
//! about (CUSUM_CAP - 1) h_i / k_i samples; they restart at 0 whenever the moving
//! averages restart (a gap, an observer restart).

use crate::threshold::{median, Threshold};
use crate::{DetectionConfig, DetectionError};
use serde::{Deserialize, Serialize};

/// At most this many CUSUM drifts per observer.
pub const MAX_DRIFTS: usize = 4;
/// A CUSUM sum is capped at CUSUM_CAP h: it bounds the time to clear.
pub const CUSUM_CAP: f64 = 2.0;
/// Siegmund's correction of the threshold for the overshoot of a Gaussian random walk.
pub const SIEGMUND_OVERSHOOT: f64 = 1.166;
/// Batch length [samples] of the batch-means estimate of the long-run variance.
pub const LRV_BATCH: usize = 1000;
/// Batches needed before that estimate is used (below, the ratio is taken as 1).
pub const LRV_MIN_BATCHES: usize = 30;

/// Which statistic each observer's residual is tested with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Statistic {
    /// The paper's: moving mean of |r| against median + kappa c_MAD MAD.
    #[default]
    Paper,
    /// Moving mean of r, two-sided around its calibrated median.
    SignedMean,
    /// Two-sided CUSUM(s) on the standardised residual.
    Cusum,
}

impl Statistic {
    pub fn name(self) -> &'static str {
        match self {
            Statistic::Paper => "paper",
            Statistic::SignedMean => "signed-mean",
            Statistic::Cusum => "cusum",
        }
    }

    /// What the moving average of the detector averages.
    #[inline]
    pub fn ma_input(self, r: f64) -> f64 {
        match self {
            Statistic::Paper => r.abs(),
            Statistic::SignedMean | Statistic::Cusum => r,
        }
    }

    /// The statistics of one observer that this statistic needs from a calibration.
    pub fn needs_residual_stats(self) -> bool {
        self != Statistic::Paper
    }
}

/// Robust statistics of one observer's residual on healthy data: everything any
/// [`Statistic`] needs, recorded by a calibration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResidualStats {
    /// The paper's threshold on the moving mean of |r| (MODEL.md 6).
    pub paper_threshold: f64,
    /// Median and MAD (eps included) of the moving mean of r.
    pub mean_median: f64,
    pub mean_mad: f64,
    /// kappa c_MAD mean_mad: the signed-mean threshold on |m - mean_median|.
    pub mean_threshold: f64,
    /// Median of r and its robust spread c_MAD MAD.
    pub r_median: f64,
    pub r_sigma: f64,
    /// Long-run variance of r over its variance (batch means of LRV_BATCH samples):
    /// 1 for white r, (1 + a)/(1 - a) for an AR(1) with pole a.
    pub r_lrv_ratio: f64,
}

/// Median and MAD (+ eps) of a slice, which is reordered.
pub fn median_mad(v: &mut [f64], eps: f64) -> (f64, f64) {
    let med = median(v);
    for x in v.iter_mut() {
        *x = (*x - med).abs();
    }
    (med, median(v) + eps)
}

/// Long-run variance over variance by batch means of `batch` samples; 1 (no
/// correction) with fewer than [`LRV_MIN_BATCHES`] batches or a constant series.
pub fn lrv_ratio(v: &[f64], batch: usize) -> f64 {
    let batch = batch.max(1);
    let nb = v.len() / batch;
    if nb < LRV_MIN_BATCHES {
        return 1.0;
    }
    let n = nb * batch;
    let mean = v[..n].iter().sum::<f64>() / n as f64;
    let var = v[..n].iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    if var.is_nan() || var <= 0.0 {
        return 1.0;
    }
    let bvar = v[..n]
        .chunks_exact(batch)
        .map(|c| (c.iter().sum::<f64>() / batch as f64 - mean).powi(2))
        .sum::<f64>()
        / (nb - 1) as f64;
    batch as f64 * bvar / var
}

/// The batch length for a series of n samples: [`LRV_BATCH`], shorter for a short
/// series so that there are [`LRV_MIN_BATCHES`] batches (too short a batch
/// underestimates the long-run variance of a slowly correlated series).
pub fn lrv_batch(n: usize) -> usize {
    LRV_BATCH.min(n / LRV_MIN_BATCHES).max(1)
}

impl ResidualStats {
    /// From the residuals r of a healthy recording and the moving means that the
    /// detector would compute on it, both with the warm-up already removed.
    /// `abs_mean` (moving mean of |r|) and `mean` (of r) are reordered.
    pub fn from_healthy(
        r: &[f64],
        abs_mean: &mut [f64],
        mean: &mut [f64],
        cfg: &DetectionConfig,
    ) -> Self {
        let paper_threshold = Threshold::from_baseline(abs_mean, cfg).threshold;
        let (mean_median, mean_mad) = median_mad(mean, cfg.eps);
        let mut rr = r.to_vec();
        let (r_median, r_mad) = median_mad(&mut rr, cfg.eps);
        Self {
            paper_threshold,
            mean_median,
            mean_mad,
            mean_threshold: cfg.kappa * cfg.c_mad * mean_mad,
            r_median,
            r_sigma: cfg.c_mad * r_mad,
            r_lrv_ratio: lrv_ratio(r, lrv_batch(r.len())),
        }
    }
}

/// Siegmund's approximation of the in-control ARL of a one-sided CUSUM with drift `k`
/// and threshold `h` on N(0, 1) data: (exp(2 k b) - 2 k b - 1) / (2 k^2), b = h + 1.166.
pub fn siegmund_arl0(k: f64, h: f64) -> f64 {
    let b = h + SIEGMUND_OVERSHOOT;
    let x = 2.0 * k * b;
    if k.abs() < 1e-12 {
        return b * b;
    }
    (x.exp() - x - 1.0) / (2.0 * k * k)
}

/// The threshold h that gives a one-sided CUSUM with drift `k` the in-control ARL
/// `arl` (Siegmund's approximation inverted by bisection; h >= 0).
pub fn cusum_threshold(k: f64, arl: f64) -> f64 {
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    while siegmund_arl0(k, hi) < arl && hi < 1e12 {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if siegmund_arl0(k, mid) < arl {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

/// The thresholds of the configured drifts: the 2 x n one-sided CUSUMs of an observer
/// share its ARL0, so each gets 2 n ARL0 (the union of rare independent alarm streams
/// has the sum of their rates).
pub fn cusum_thresholds(cfg: &DetectionConfig) -> Vec<f64> {
    let n = cfg.cusum_drifts.len().max(1) as f64;
    cfg.cusum_drifts
        .iter()
        .map(|&k| cusum_threshold(k, 2.0 * n * cfg.cusum_arl0_samples))
        .collect()
}

/// Checks the statistic-specific keys of a detection config.
pub(crate) fn validate(cfg: &DetectionConfig) -> Result<(), DetectionError> {
    if cfg.statistic == Statistic::Cusum || !cfg.cusum_drifts.is_empty() {
        if cfg.cusum_drifts.is_empty() || cfg.cusum_drifts.len() > MAX_DRIFTS {
            return Err(DetectionError::Config(format!(
                "cusum_drifts needs 1..{MAX_DRIFTS} values, got {}",
                cfg.cusum_drifts.len()
            )));
        }
        if let Some(k) = cfg
            .cusum_drifts
            .iter()
            .find(|k| !(k.is_finite() && **k > 0.0))
        {
            return Err(DetectionError::Config(format!(
                "cusum_drifts: {k} must be finite and > 0"
            )));
        }
    }
    if !(cfg.cusum_arl0_samples.is_finite() && cfg.cusum_arl0_samples >= 1.0) {
        return Err(DetectionError::Config(format!(
            "cusum_arl0_samples = {} must be finite and >= 1",
            cfg.cusum_arl0_samples
        )));
    }
    Ok(())
}

/// The decision of one observer once its parameters are known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rule {
    /// m > threshold (m = moving mean of |r|).
    Paper { threshold: f64 },
    /// |m - center| > threshold (m = moving mean of r); one-sided: m - center >
    /// threshold.
    SignedMean {
        center: f64,
        threshold: f64,
        one_sided: bool,
    },
    /// CUSUMs on z = (r - center) / scale; one-sided: only the upper sums g+ decide.
    Cusum {
        center: f64,
        scale: f64,
        n: usize,
        drift: [f64; MAX_DRIFTS],
        h: [f64; MAX_DRIFTS],
        one_sided: bool,
    },
}

/// The sums of one observer's CUSUMs: [g+, g-] per drift.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CusumState {
    g: [[f64; 2]; MAX_DRIFTS],
}

impl CusumState {
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

impl Rule {
    fn cusum(cfg: &DetectionConfig, center: f64, scale: f64) -> Self {
        let hs = cusum_thresholds(cfg);
        let mut drift = [0.0; MAX_DRIFTS];
        let mut h = [f64::INFINITY; MAX_DRIFTS];
        for (i, (&k, &hi)) in cfg.cusum_drifts.iter().zip(&hs).enumerate() {
            drift[i] = k;
            h[i] = hi;
        }
        Rule::Cusum {
            center,
            scale: scale.max(cfg.eps),
            n: cfg.cusum_drifts.len(),
            drift,
            h,
            one_sided: cfg.one_sided,
        }
    }

    /// From the calibrated statistics of the observer.
    pub fn from_stats(cfg: &DetectionConfig, s: &ResidualStats) -> Self {
        match cfg.statistic {
            Statistic::Paper => Rule::Paper {
                threshold: s.paper_threshold,
            },
            Statistic::SignedMean => Rule::SignedMean {
                center: s.mean_median,
                threshold: s.mean_threshold,
                one_sided: cfg.one_sided,
            },
            Statistic::Cusum => {
                Rule::cusum(cfg, s.r_median, s.r_sigma * s.r_lrv_ratio.max(1.0).sqrt())
            }
        }
    }

    /// From a baseline of the values the detector collects for the statistic (moving
    /// mean of |r|, moving mean of r, or r itself), reordered. The returned
    /// [`Threshold`] is what the detector reports: the paper's for `paper`; the center,
    /// MAD and threshold on |m - center| for `signed-mean`; threshold 1 on max g / h for
    /// `cusum`.
    pub fn from_baseline(cfg: &DetectionConfig, v: &mut [f64]) -> (Self, Threshold) {
        let samples = v.len();
        match cfg.statistic {
            Statistic::Paper => {
                let t = Threshold::from_baseline(v, cfg);
                (
                    Rule::Paper {
                        threshold: t.threshold,
                    },
                    t,
                )
            }
            Statistic::SignedMean => {
                let (center, mad) = median_mad(v, cfg.eps);
                let rule = Rule::SignedMean {
                    center,
                    threshold: cfg.kappa * cfg.c_mad * mad,
                    one_sided: cfg.one_sided,
                };
                (rule, rule.reported(mad, samples))
            }
            Statistic::Cusum => {
                let lrv = lrv_ratio(v, lrv_batch(v.len()));
                let (center, mad) = median_mad(v, cfg.eps);
                let rule = Rule::cusum(cfg, center, cfg.c_mad * mad * lrv.max(1.0).sqrt());
                (rule, rule.reported(mad, samples))
            }
        }
    }

    /// The threshold as the detector reports it.
    pub fn reported(&self, mad: f64, samples: usize) -> Threshold {
        match *self {
            Rule::Paper { threshold } => Threshold {
                median: f64::NAN,
                mad: f64::NAN,
                threshold,
                samples,
            },
            Rule::SignedMean {
                center, threshold, ..
            } => Threshold {
                median: center,
                mad,
                threshold,
                samples,
            },
            Rule::Cusum { center, .. } => Threshold {
                median: center,
                mad,
                threshold: 1.0,
                samples,
            },
        }
    }

    /// Updates the CUSUM state with r (a voting sample) and returns the statistic
    /// compared with the reported threshold and whether it is above.
    #[inline]
    pub fn decide(&self, m: f64, r: f64, state: &mut CusumState) -> (f64, bool) {
        match *self {
            Rule::Paper { threshold } => (m, m > threshold),
            Rule::SignedMean {
                center,
                threshold,
                one_sided,
            } => {
                let d = signed_excursion(m - center, one_sided);
                (d, d > threshold)
            }
            Rule::Cusum {
                center,
                scale,
                n,
                drift,
                h,
                one_sided,
            } => {
                let z = (r - center) / scale;
                let mut score = 0.0f64;
                for i in 0..n {
                    let cap = CUSUM_CAP * h[i];
                    let g = &mut state.g[i];
                    g[0] = (g[0] + z - drift[i]).clamp(0.0, cap);
                    g[1] = (g[1] - z - drift[i]).clamp(0.0, cap);
                    score = score.max(cusum_sum(g, one_sided) / h[i]);
                }
                (score, score > 1.0)
            }
        }
    }

    /// The statistic without consuming a sample (an observer that does not vote).
    #[inline]
    pub fn score(&self, m: f64, state: &CusumState) -> f64 {
        match *self {
            Rule::Paper { .. } => m,
            Rule::SignedMean {
                center, one_sided, ..
            } => signed_excursion(m - center, one_sided),
            Rule::Cusum {
                n, h, one_sided, ..
            } => (0..n)
                .map(|i| cusum_sum(&state.g[i], one_sided) / h[i])
                .fold(0.0, f64::max),
        }
    }
}

/// The signed mean's excursion from its centre: |d|, or d itself one-sided (an
/// excursion below is then negative and never above a threshold).
#[inline]
fn signed_excursion(d: f64, one_sided: bool) -> f64 {
    if one_sided {
        d
    } else {
        d.abs()
    }
}

/// The CUSUM sum that decides: the larger of g+ and g-, or g+ alone one-sided.
#[inline]
fn cusum_sum(g: &[f64; 2], one_sided: bool) -> f64 {
    if one_sided {
        g[0]
    } else {
        g[0].max(g[1])
    }
}

/// The whitening pole of a one-step parity residual q (MODEL.md 5): the lambda in
/// [0, 1) that minimises sum r_k^2 for r_k = lambda r_{k-1} + q_k. For q an invertible
/// MA(1), q_k = e_k - theta e_{k-1}, this is the conditional-least-squares estimate of
/// theta, and r = e is white. Near theta = 1 (a nearly differenced noise) the moment
/// estimate from the lag-1 autocorrelation cannot resolve theta; least squares converges
/// like 1/n there. Returns 0 for theta <= 0 (then F = 0: r = q, already white or better
/// left alone). A coarse grid in log(1 - lambda), then golden-section refinement.
pub fn fit_whitening_pole(q: &[f64]) -> f64 {
    let css = |lambda: f64| {
        let mut r = 0.0;
        let mut s = 0.0;
        for &x in q {
            r = lambda * r + x;
            s += r * r;
        }
        s
    };
    // Candidates: 0 and 1 - 10^-e for e in (0, 6], 20 per decade.
    let mut best = (0.0, css(0.0));
    let mut grid = vec![0.0];
    for i in 1..=120 {
        let lam = 1.0 - 10f64.powf(-(i as f64) / 20.0);
        grid.push(lam);
        let s = css(lam);
        if s < best.1 {
            best = (lam, s);
        }
    }
    let at = grid.iter().position(|&l| l == best.0).unwrap_or(0);
    let lo_i = at.saturating_sub(1);
    let hi_i = (at + 1).min(grid.len() - 1);
    let (mut a, mut b) = (grid[lo_i], grid[hi_i]);
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (css(c), css(d));
    for _ in 0..60 {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = css(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = css(d);
        }
    }
    let lam = 0.5 * (a + b);
    let lam = if css(lam) <= best.1 { lam } else { best.0 };
    // An optimum at the boundary 0 (theta <= 0) converges to rounding noise above it.
    if lam < 1e-9 {
        0.0
    } else {
        lam
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn siegmund_inverts() {
        for k in [0.025, 0.25, 0.5] {
            for arl in [1e4, 1e8, 1e10] {
                let h = cusum_threshold(k, arl);
                assert!((siegmund_arl0(k, h) / arl - 1.0).abs() < 1e-9, "{k} {arl}");
            }
        }
        // The textbook value: k = 0.5, h = 4 gives ARL0 about 336 by Siegmund.
        let a = siegmund_arl0(0.5, 4.0);
        assert!((a - 336.0).abs() < 5.0, "{a}");
    }

    /// A deterministic white sequence, uniform on [-0.5, 0.5) (xorshift64).
    fn white_noise(seed: u64, n: usize) -> Vec<f64> {
        let mut x = seed;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect()
    }

    /// One-sided, an excursion below the centre never raises (no fault of the observer
    /// makes one); two-sided, it does; above the centre both raise alike.
    #[test]
    fn one_sided_rules_ignore_excursions_below_the_centre() {
        for one_sided in [false, true] {
            let mean = Rule::SignedMean {
                center: 0.5,
                threshold: 1.0,
                one_sided,
            };
            let mut st = CusumState::default();
            assert_eq!(mean.decide(-1.0, 0.0, &mut st).1, !one_sided);
            assert!(mean.decide(2.0, 0.0, &mut st).1);
            let cfg = DetectionConfig {
                statistic: Statistic::Cusum,
                one_sided,
                ..DetectionConfig::default()
            };
            let cusum = Rule::cusum(&cfg, 0.0, 1.0);
            let mut st = CusumState::default();
            let below = (0..10_000).any(|_| cusum.decide(0.0, -3.0, &mut st).1);
            assert_eq!(below, !one_sided, "one-sided {one_sided}");
            let mut st = CusumState::default();
            assert!((0..10_000).any(|_| cusum.decide(0.0, 3.0, &mut st).1));
        }
        let paper = DetectionConfig {
            one_sided: true,
            ..DetectionConfig::default()
        };
        assert!(paper.validate().is_err(), "the paper's |r| has no side");
    }

    #[test]
    fn lrv_ratio_of_white_noise_is_one() {
        let v = white_noise(12345, 200_000);
        let r = lrv_ratio(&v, LRV_BATCH);
        assert!((r - 1.0).abs() < 0.3, "{r}");
        // AR(1) with pole 0.9: (1 + 0.9) / (1 - 0.9) = 19.
        let mut y = 0.0;
        let ar: Vec<f64> = v
            .iter()
            .map(|e| {
                y = 0.9 * y + e;
                y
            })
            .collect();
        let r = lrv_ratio(&ar, LRV_BATCH);
        assert!((r / 19.0 - 1.0).abs() < 0.3, "{r}");
    }

    #[test]
    fn whitening_pole_recovers_an_ma1_root() {
        let e = white_noise(99, 200_000);
        for theta in [0.0, 0.5, 0.8, 0.99, 0.996] {
            let q: Vec<f64> = (0..e.len())
                .map(|k| e[k] - if k > 0 { theta * e[k - 1] } else { 0.0 })
                .collect();
            let lam = fit_whitening_pole(&q);
            let tol = if theta > 0.9 { 2e-3 } else { 1e-2 };
            assert!((lam - theta).abs() < tol, "theta {theta}: {lam}");
        }
    }
}
