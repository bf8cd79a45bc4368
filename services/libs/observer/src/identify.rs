//! Model parameters from a healthy recording.
//!
//! A plant that differs from the design model biases the residuals, and the bias moves
//! with the operating point: a UA 10 % low looks to observer 4 like a 0.9 leak, so a
//! median calibrated at one point cannot absorb it. On healthy data every residual
//! should have zero mean, so the parameters are fitted to make it so: Gauss-Newton on
//! the block means of the one-step parity residuals q_j (the bank with F_j = 0) of the
//! bank designed with the candidate parameters (its own equilibrium, Jacobians and W_j,
//! the configured discretisation and schedule). The W_j are blind to the disturbances,
//! so the unknown heat load does not enter. Block means, not samples: the sensor noise
//! enters q through A, which depends on the parameters, and would pull a per-sample
//! least-squares fit towards the parameters that amplify the noise least; over a block
//! that term telescopes away. UA shows at every operating point. The HEX coolant mass
//! shows only in fast coolant-flow transients: a healthy take-off recording (and a
//! +-0.1 pump and fan bump test, tried) leaves it at +-40 % or worse, and the fit is
//! then refused ([`MAX_RELATIVE_SIGMA`]) rather than returned.

use crate::{BankDesign, ObserverBank, ObserverConfig, ObserverError};
use nalgebra::{DMatrix, DVector};
use tms_plant::{
    excitation_for, OperatingPoint, PlantParams, TmsPlant, Vector2, Vector4, Vector6, IDENTIFIABLE,
};

/// The length of a block mean [s] (250 samples at 500 Hz).
pub const BLOCK_S: f64 = 0.5;

/// Samples per block mean at sample time `t_s`.
pub fn block_samples(t_s: f64) -> usize {
    tms_plant::samples_in(BLOCK_S, t_s)
}

/// A fitted parameter whose standard deviation exceeds this fraction of its value is
/// refused rather than returned.
pub const MAX_RELATIVE_SIGMA: f64 = 0.02;

#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    #[error("unknown parameter {0:?}: identifiable are {list}", list = IDENTIFIABLE.join(", "))]
    UnknownParameter(String),
    #[error("parameter {0} is named twice")]
    Duplicate(String),
    #[error("the recording has {have} samples; identification needs at least {need} (4 blocks of {BLOCK_S} s)")]
    TooShort { have: usize, need: usize },
    #[error("the design fails at candidate parameters {at}: {source}")]
    Design { at: String, source: ObserverError },
    #[error("the plant model fails at candidate parameters {at}: {why}")]
    Plant { at: String, why: String },
    #[error("the parameters are not identifiable from this recording (normal matrix singular): record a transient, e.g. a heat step, or identify fewer")]
    NotIdentifiable,
    #[error("{key} is not identifiable from this recording: fitted {value:.6e} +- {sigma:.2e} (more than {MAX_RELATIVE_SIGMA} relative); it needs {hint}; leave {key} out", hint = tms_plant::excitation_for(key))]
    Unidentifiable {
        key: &'static str,
        value: f64,
        sigma: f64,
    },
}

/// One fitted parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct FittedParameter {
    pub key: &'static str,
    pub nominal: f64,
    pub value: f64,
    /// One standard deviation: from the fit's normal matrix and residual spread, widened
    /// for block errors correlated over [`CORRELATION_SPAN_S`] (plant parameters and
    /// sensor lags alike).
    pub sigma: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    pub parameters: Vec<FittedParameter>,
    /// The plant parameters with the fitted values set.
    pub params: PlantParams,
    pub iterations: usize,
    pub blocks: usize,
    /// RMS of the normalised block means before and after (about 1 when only noise is left).
    pub rms_before: f64,
    pub rms_after: f64,
}

/// Normalised block means of q_j for plant parameters `p`: one entry per (block,
/// observer), each divided by the spread of the block means observed at the nominal
/// parameters (`scale`), or the raw means when `scale` is None.
fn block_means(
    p: &PlantParams,
    op: &OperatingPoint,
    cfg: &ObserverConfig,
    rec: &[(Vector6, Vector2)],
    at: &str,
) -> Result<Vec<[f64; 4]>, IdentifyError> {
    let plant = TmsPlant::new(p.clone()).map_err(|e| IdentifyError::Plant {
        at: at.into(),
        why: e.to_string(),
    })?;
    let disc = cfg
        .discretisation(p.t_s)
        .map_err(|source| IdentifyError::Design {
            at: at.into(),
            source,
        })?;
    let lin = plant
        .linearise_by(op, disc)
        .map_err(|e| IdentifyError::Plant {
            at: at.into(),
            why: e.to_string(),
        })?;
    let mut parity = cfg.clone();
    parity.lambda = Some([0.0; 4]);
    let design =
        BankDesign::new(&lin, plant.p.t_s, &parity).map_err(|source| IdentifyError::Design {
            at: at.into(),
            source,
        })?;
    let mut bank = ObserverBank::new(&plant, design);
    let block = block_samples(plant.p.t_s);
    let mut out = Vec::with_capacity(rec.len() / block);
    let mut sum = [0.0; 4];
    // The first block holds the start-up (q_0 = W (y_0 - x0)): skipped.
    for (k, (y, u)) in rec.iter().enumerate() {
        let r = bank.step(y, u).r;
        if k < block {
            continue;
        }
        for j in 0..4 {
            sum[j] += r[j];
        }
        if (k + 1) % block == 0 {
            out.push(sum.map(|s| s / block as f64));
            sum = [0.0; 4];
        }
    }
    Ok(out)
}

fn describe(keys: &[&'static str], p: &PlantParams) -> String {
    keys.iter()
        .map(|k| format!("{k} = {}", p.identifiable(k).unwrap_or(f64::NAN)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The keys asked for, each one of [`IDENTIFIABLE`] and named once.
fn parse_keys(keys: &[String]) -> Result<Vec<&'static str>, IdentifyError> {
    let mut ks: Vec<&'static str> = Vec::new();
    for k in keys {
        let Some(&key) = IDENTIFIABLE.iter().find(|i| **i == k.as_str()) else {
            return Err(IdentifyError::UnknownParameter(k.clone()));
        };
        if ks.contains(&key) {
            return Err(IdentifyError::Duplicate(k.clone()));
        }
        ks.push(key);
    }
    Ok(ks)
}

/// The spread of the block means per observer, robustly (from the median absolute
/// difference of neighbours): the noise level of a block mean, so that every observer
/// counts alike. 1 where it cannot be told.
pub fn block_noise(m: &[[f64; 4]]) -> [f64; 4] {
    std::array::from_fn(|j| {
        let mut d: Vec<f64> = m.windows(2).map(|w| (w[1][j] - w[0][j]).abs()).collect();
        d.sort_by(f64::total_cmp);
        // |difference of two block means| has median 0.954 sigma_diff = 1.349 sigma.
        let s = d.get(d.len() / 2).copied().unwrap_or(0.0) / 1.349;
        if s > 0.0 && s.is_finite() {
            s
        } else {
            1.0
        }
    })
}

/// Where a damped Gauss-Newton ended: the scale factors, their residual, the Jacobian
/// and normal matrix at the last step, and the iterations taken.
struct Fit {
    s: Vec<f64>,
    e: DVector<f64>,
    jac: DMatrix<f64>,
    jtj: DMatrix<f64>,
    iterations: usize,
}

/// Minimises |residual(s)|^2 over the scale factors s from all-ones (residual `e0`
/// there): forward-difference Jacobians, the step halved until the cost falls, factors
/// kept in [0.2, 5].
fn gauss_newton(
    n: usize,
    e0: DVector<f64>,
    residual: impl Fn(&[f64]) -> Result<DVector<f64>, IdentifyError> + Sync,
) -> Result<Fit, IdentifyError> {
    gauss_newton_from(vec![1.0; n], e0, SCALE_BOUNDS, residual)
}

/// The range a scale factor is kept in.
const SCALE_BOUNDS: [f64; 2] = [0.2, 5.0];

/// [`gauss_newton`] from the point `s0` (residual `e0` there), each coordinate kept in
/// `bounds`.
fn gauss_newton_from(
    s0: Vec<f64>,
    e0: DVector<f64>,
    bounds: [f64; 2],
    residual: impl Fn(&[f64]) -> Result<DVector<f64>, IdentifyError> + Sync,
) -> Result<Fit, IdentifyError> {
    let n = s0.len();
    let mut fit = Fit {
        s: s0,
        jac: DMatrix::<f64>::zeros(0, n),
        e: e0,
        jtj: DMatrix::<f64>::zeros(n, n),
        iterations: 0,
    };
    for _ in 0..12 {
        fit.iterations += 1;
        let h = 1e-4;
        let mut jac = DMatrix::<f64>::zeros(fit.e.len(), n);
        // Forward differences: n evaluations (the residual at s is known), half of what
        // central ones cost; their O(h) error is 1e-4 of a scale factor's effect, far
        // below what moves the step or the sigmas. They are independent: spread over
        // the cores (scoped threads, no pool; the result does not depend on their number).
        let points: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                let mut s = fit.s.clone();
                // Stepped inward at the upper bound, so the point stays in range.
                s[i] += if s[i] + h > bounds[1] { -h } else { h };
                s
            })
            .collect();
        let threads = std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .min(n);
        let chunk = n.div_ceil(threads.max(1));
        let evals: Vec<Result<DVector<f64>, IdentifyError>> = std::thread::scope(|sc| {
            let handles: Vec<_> = points
                .chunks(chunk)
                .map(|ps| sc.spawn(|| ps.iter().map(|p| residual(p)).collect::<Vec<_>>()))
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().unwrap_or_default())
                .collect()
        });
        if evals.len() != n {
            return Err(IdentifyError::NotIdentifiable);
        }
        for (i, (ep, p)) in evals.into_iter().zip(&points).enumerate() {
            let step = p[i] - fit.s[i];
            jac.set_column(i, &((ep? - &fit.e) / step));
        }
        fit.jtj = jac.transpose() * &jac;
        let g = jac.transpose() * &fit.e;
        fit.jac = jac;
        // Levenberg damping, tiny: a direction the data hardly pins takes a bounded
        // step instead of failing the factorisation (its sigma then refuses it).
        let mut damped = fit.jtj.clone();
        let tr = (0..n).map(|i| damped[(i, i)]).sum::<f64>().max(1e-300) / n as f64;
        for i in 0..n {
            damped[(i, i)] += 1e-9 * tr;
        }
        let Some(step) = damped.cholesky().map(|c| c.solve(&(-g))) else {
            return Err(IdentifyError::NotIdentifiable);
        };
        let mut t = 1.0;
        let mut accepted = false;
        let cost_before = fit.e.norm_squared();
        for _ in 0..8 {
            let cand: Vec<f64> = fit
                .s
                .iter()
                .zip(step.iter())
                .map(|(a, b)| (a + t * b).clamp(bounds[0], bounds[1]))
                .collect();
            if let Ok(ec) = residual(&cand) {
                if ec.norm_squared() < fit.e.norm_squared() {
                    fit.s = cand;
                    fit.e = ec;
                    accepted = true;
                    break;
                }
            }
            t /= 2.0;
        }
        // Converged: no step, a step too small to matter, or a cost that hardly fell.
        if !accepted
            || step.amax() * t < 1e-7
            || cost_before - fit.e.norm_squared() < 1e-5 * cost_before
        {
            break;
        }
    }
    Ok(fit)
}

/// The fitted values with their standard deviations; one too uncertain is refused.
fn fitted_parameters(
    ks: &[&'static str],
    nominal: &PlantParams,
    fit: &Fit,
) -> Result<Vec<FittedParameter>, IdentifyError> {
    if fit.jtj.clone().try_inverse().is_none() {
        return Err(IdentifyError::NotIdentifiable);
    }
    let rel = relative_sigmas(fit, Some(PLANT_FIT_ROWS));
    let parameters: Vec<FittedParameter> = ks
        .iter()
        .enumerate()
        .map(|(i, k)| {
            let nominal_v = nominal.identifiable(k).unwrap_or(f64::NAN);
            let value = nominal_v * fit.s[i];
            FittedParameter {
                key: k,
                nominal: nominal_v,
                value,
                sigma: value.abs() * rel[i],
            }
        })
        .collect();
    if let Some(p) = parameters
        .iter()
        .find(|p| p.sigma.is_nan() || p.sigma > MAX_RELATIVE_SIGMA * p.value.abs())
    {
        return Err(IdentifyError::Unidentifiable {
            key: p.key,
            value: p.value,
            sigma: p.sigma,
        });
    }
    Ok(parameters)
}

/// Fits `keys` (each one of [`IDENTIFIABLE`]) on the healthy recording `rec` (y, u per
/// sample), starting from `nominal`: the block means of q_j, normalised by their noise
/// level at the nominal parameters, driven to zero by Gauss-Newton on scale factors.
pub fn identify(
    nominal: &PlantParams,
    op: &OperatingPoint,
    cfg: &ObserverConfig,
    rec: &[(Vector6, Vector2)],
    keys: &[String],
) -> Result<Identification, IdentifyError> {
    let ks = parse_keys(keys)?;
    let need = 4 * block_samples(nominal.t_s);
    if rec.len() < need {
        return Err(IdentifyError::TooShort {
            have: rec.len(),
            need,
        });
    }
    let with = |s: &[f64]| -> PlantParams {
        let mut p = nominal.clone();
        for (k, f) in ks.iter().zip(s) {
            let v = nominal.identifiable(k).unwrap_or(1.0);
            p.set_identifiable(k, v * f);
        }
        p
    };
    let m0 = block_means(&with(&vec![1.0; ks.len()]), op, cfg, rec, "nominal")?;
    let scale = block_noise(&m0);
    let normalised = |m: &[[f64; 4]]| {
        DVector::from_iterator(
            m.len() * 4,
            m.iter().flat_map(|b| (0..4).map(move |j| b[j] / scale[j])),
        )
    };
    let residual = |s: &[f64]| -> Result<DVector<f64>, IdentifyError> {
        let p = with(s);
        Ok(normalised(&block_means(
            &p,
            op,
            cfg,
            rec,
            &describe(&ks, &p),
        )?))
    };
    let rms = |e: &DVector<f64>| (e.norm_squared() / e.len().max(1) as f64).sqrt();
    let e0 = normalised(&m0);
    let rms_before = rms(&e0);
    let fit = gauss_newton(ks.len(), e0, residual)?;
    Ok(Identification {
        parameters: fitted_parameters(&ks, nominal, &fit)?,
        params: with(&fit.s),
        iterations: fit.iterations,
        blocks: fit.e.len() / 4,
        rms_before,
        rms_after: rms(&fit.e),
    })
}

/// A parameter identification declined to fit, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct RefusedParameter {
    pub key: &'static str,
    /// The value it would have had, and its standard deviation (infinite: the data
    /// does not move the residuals along it at all).
    pub value: f64,
    pub sigma: f64,
    /// The excitation that would pin it ([`tms_plant::excitation_for`]).
    pub needs: &'static str,
}

/// Every candidate that the recording pins, fitted together; the others refused.
#[derive(Debug, Clone, PartialEq)]
pub struct PinnedIdentification {
    pub fit: Identification,
    pub refused: Vec<RefusedParameter>,
}

/// How the rows of a fit's residual are correlated: `rows_per_block` rows (one per
/// observer) per block mean, blocks correlated up to `lags` blocks apart.
#[derive(Debug, Clone, Copy)]
struct Correlation {
    rows_per_block: usize,
    lags: usize,
}

/// The span over which a healthy recording's block-mean errors stay correlated [s]: the
/// model error a heat load away from the design point leaves (the design decouples the
/// disturbances exactly only there) moves with the heat, over seconds and more, and the
/// coloured sensor noise over seconds.
pub const CORRELATION_SPAN_S: f64 = 10.0;

/// The plant fit's residual: four observers per block, blocks correlated over
/// [`CORRELATION_SPAN_S`].
const PLANT_FIT_ROWS: Correlation = Correlation {
    rows_per_block: 4,
    lags: (CORRELATION_SPAN_S / BLOCK_S) as usize,
};

/// The lag fit's residual: two thermocouples per block, blocks correlated over
/// [`CORRELATION_SPAN_S`] (the same model error as the plant fit's, read at the HEX
/// temperatures; the +-1 s detrending adds short negative correlations of its own).
const LAG_FIT_ROWS: Correlation = Correlation {
    rows_per_block: LAG_CHANNELS.len(),
    lags: (CORRELATION_SPAN_S / LAG_BLOCK_S) as usize,
};

/// Relative standard deviations of the scale factors from a fit's normal matrix
/// (pseudo-inverse: a direction the data does not see gets an infinite sigma). With
/// `correlated`, the larger of the white-error figure and the sandwich one with a
/// Newey-West long-run covariance of the blocks' scores: block means whose errors are
/// correlated (a slow model error, coloured noise) pin a parameter less than as many
/// independent ones would, and a white-error sigma then claims a precision the fit does
/// not have (seen: UA 13 of its white sigmas off on a rig running 2.4 kW of conditioning
/// heat below the design point).
fn relative_sigmas(fit: &Fit, correlated: Option<Correlation>) -> Vec<f64> {
    let n = fit.s.len();
    let dof = (fit.e.len() as f64 - n as f64).max(1.0);
    let sigma2 = fit.e.norm_squared() / dof;
    let eig = fit.jtj.clone().symmetric_eigen();
    let top = eig.eigenvalues.amax();
    let mut pinv = DMatrix::<f64>::zeros(n, n);
    let mut unpinned = vec![false; n];
    for (m, &l) in eig.eigenvalues.iter().enumerate() {
        let v = eig.eigenvectors.column(m);
        if l > 1e-12 * top && l > 0.0 {
            pinv += v * v.transpose() / l;
        } else {
            for (i, u) in unpinned.iter_mut().enumerate() {
                *u |= v[i].abs() > 1e-6;
            }
        }
    }
    let sandwich = correlated
        .and_then(|c| long_run_score_covariance(fit, c))
        .map(|s| &pinv * s * &pinv);
    (0..n)
        .map(|i| {
            if unpinned[i] {
                return f64::INFINITY;
            }
            let white = pinv[(i, i)] * sigma2;
            let var = sandwich.as_ref().map_or(white, |h| h[(i, i)].max(white));
            var.max(0.0).sqrt() / fit.s[i].abs().max(1e-12)
        })
        .collect()
}

/// The Newey-West (Bartlett-weighted) long-run covariance of the fit's score J^T e,
/// summed block by block; None when the Jacobian does not match the residual.
fn long_run_score_covariance(fit: &Fit, c: Correlation) -> Option<DMatrix<f64>> {
    let (rows, n) = (fit.e.len(), fit.s.len());
    if fit.jac.nrows() != rows || fit.jac.ncols() != n || c.rows_per_block == 0 {
        return None;
    }
    let scores: Vec<DVector<f64>> = (0..rows / c.rows_per_block)
        .map(|b| {
            let r = b * c.rows_per_block..(b + 1) * c.rows_per_block;
            let mut g = DVector::<f64>::zeros(n);
            for i in r {
                g += fit.jac.row(i).transpose() * fit.e[i];
            }
            g
        })
        .collect();
    let mut s = DMatrix::<f64>::zeros(n, n);
    for g in &scores {
        s += g * g.transpose();
    }
    for l in 1..=c.lags.min(scores.len().saturating_sub(1)) {
        let w = 1.0 - l as f64 / (c.lags + 1) as f64;
        for (a, b) in scores.iter().zip(&scores[l..]) {
            let cross = a * b.transpose();
            s += (&cross + cross.transpose()) * w;
        }
    }
    Some(s * (rows as f64 / (rows as f64 - n as f64).max(1.0)))
}

/// The candidate known worst, if any is known worse than `max_relative_sigma` (or not
/// at all: NaN).
fn least_pinned(rel: &[f64], max_relative_sigma: f64) -> Option<usize> {
    rel.iter()
        .enumerate()
        .filter(|(_, r)| r.is_nan() || **r > max_relative_sigma)
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
}

/// The fitted values of `keys` (scales `s` of their nominal values) with their sigmas
/// from the relative ones of [`relative_sigmas`] (pseudo-inverse: the pinned fit's).
fn pinned_parameters(
    nominal: &PlantParams,
    keys: &[&'static str],
    s: &[f64],
    rel: &[f64],
) -> Vec<FittedParameter> {
    keys.iter()
        .enumerate()
        .map(|(i, k)| {
            let v = nominal.identifiable(k).unwrap_or(f64::NAN);
            FittedParameter {
                key: k,
                nominal: v,
                value: v * s[i],
                sigma: (v * s[i]).abs() * rel[i],
            }
        })
        .collect()
}

/// Fits every one of `candidates` that the healthy recording `rec` pins to
/// `max_relative_sigma`: all together by Gauss-Newton as [`identify`], then the least
/// pinned one above the limit is refused (reset to its nominal value) and the others
/// refitted from where they were, until every one left is pinned. A parameter the
/// recording does not excite is refused with the excitation that would pin it.
pub fn identify_pinned(
    nominal: &PlantParams,
    op: &OperatingPoint,
    cfg: &ObserverConfig,
    rec: &[(Vector6, Vector2)],
    candidates: &[String],
    max_relative_sigma: f64,
    mut progress: impl FnMut(&str),
) -> Result<PinnedIdentification, IdentifyError> {
    let mut ks = parse_keys(candidates)?;
    let need = 4 * block_samples(nominal.t_s);
    if rec.len() < need {
        return Err(IdentifyError::TooShort {
            have: rec.len(),
            need,
        });
    }
    let with = |ks: &[&'static str], s: &[f64]| -> PlantParams {
        let mut p = nominal.clone();
        for (k, f) in ks.iter().zip(s) {
            let v = nominal.identifiable(k).unwrap_or(1.0);
            p.set_identifiable(k, v * f);
        }
        p
    };
    let m0 = block_means(nominal, op, cfg, rec, "nominal")?;
    let scale = block_noise(&m0);
    let normalised = |m: &[[f64; 4]]| {
        DVector::from_iterator(
            m.len() * 4,
            m.iter().flat_map(|b| (0..4).map(move |j| b[j] / scale[j])),
        )
    };
    let rms = |e: &DVector<f64>| (e.norm_squared() / e.len().max(1) as f64).sqrt();
    let e0 = normalised(&m0);
    let rms_before = rms(&e0);
    let mut refused = Vec::new();
    let mut s = vec![1.0; ks.len()];
    let mut e = e0.clone();
    let mut iterations = 0;
    loop {
        if ks.is_empty() {
            return Ok(PinnedIdentification {
                fit: Identification {
                    parameters: Vec::new(),
                    params: nominal.clone(),
                    iterations,
                    blocks: e0.len() / 4,
                    rms_before,
                    rms_after: rms_before,
                },
                refused,
            });
        }
        progress(&format!("fitting {}", ks.join(", ")));
        let keys = ks.clone();
        let residual = |s: &[f64]| -> Result<DVector<f64>, IdentifyError> {
            let p = with(&keys, s);
            Ok(normalised(&block_means(
                &p,
                op,
                cfg,
                rec,
                &describe(&keys, &p),
            )?))
        };
        let fit = gauss_newton_from(s.clone(), e.clone(), SCALE_BOUNDS, residual)?;
        iterations += fit.iterations;
        let rel = relative_sigmas(&fit, Some(PLANT_FIT_ROWS));
        match least_pinned(&rel, max_relative_sigma) {
            None => {
                return Ok(PinnedIdentification {
                    fit: Identification {
                        parameters: pinned_parameters(nominal, &ks, &fit.s, &rel),
                        params: with(&ks, &fit.s),
                        iterations,
                        blocks: fit.e.len() / 4,
                        rms_before,
                        rms_after: rms(&fit.e),
                    },
                    refused,
                });
            }
            Some(i) => {
                let key = ks[i];
                let v = nominal.identifiable(key).unwrap_or(f64::NAN);
                refused.push(RefusedParameter {
                    key,
                    value: v * fit.s[i],
                    sigma: (v * fit.s[i]).abs() * rel[i],
                    needs: excitation_for(key),
                });
                progress(&format!(
                    "{key} not pinned by this recording (+-{:.1} %): kept at {v}",
                    100.0 * rel[i]
                ));
                ks.remove(i);
                s = fit.s.clone();
                s.remove(i);
                let p = with(&ks, &s);
                e = normalised(&block_means(&p, op, cfg, rec, &describe(&ks, &p))?);
            }
        }
    }
}

/// The channels whose sensor lag is fitted: the HEX thermocouples (T_h_out, T_c_out).
/// T_fc's is refused: its own equation carries the unknown stack heat, so the model
/// cannot say what T_fc should read, and the HEX hardly sees its fast part.
pub const LAG_CHANNELS: [usize; 2] = [1, 2];

/// The channel whose lag is not fitted, and why.
pub const LAG_UNFITTED: [(usize, &str); 1] = [(
    0,
    "a model of T_fc's own response, which the unknown stack heat drives (its lag is not fitted)",
)];

/// Block length of the lag fit's comparison [s].
pub const LAG_BLOCK_S: f64 = 0.1;

/// Blocks on each side whose mean is taken off each block mean (+-1 s): an offset of the
/// simulated HEX temperatures (the unknown conditioning heat, a steady model error) is
/// not a lag.
pub const LAG_DETREND_BLOCKS: usize = 10;

/// The key of channel i's sensor lag in reports (`[observer.sensor_lag] lag_s[i]`).
pub const LAG_KEYS: [&str; 6] = [
    "sensor_lag_s.T_fc",
    "sensor_lag_s.T_h_out",
    "sensor_lag_s.T_c_out",
    "sensor_lag_s.w_pump",
    "sensor_lag_s.I_pump",
    "sensor_lag_s.w_fan",
];

/// A fitted sensor lag whose standard deviation exceeds this fraction of its value (or
/// that is not above zero) is refused: the channel stays uncompensated.
pub const LAG_MAX_RELATIVE_SIGMA: f64 = 0.1;

/// What would pin a HEX thermocouple's lag that a recording left unpinned.
pub const LAG_NEEDS: &str = "fast HEX transients: pump and fan command steps";

/// The sensor lags a healthy recording pins.
#[derive(Debug, Clone, PartialEq)]
pub struct LagIdentification {
    /// Each pinned lag [s] with its standard deviation (key [`LAG_KEYS`], nominal 0).
    pub fitted: Vec<FittedParameter>,
    /// Each thermocouple whose lag the recording does not pin (or shows none of), or
    /// that is not fitted ([`LAG_UNFITTED`]): not compensated.
    pub refused: Vec<RefusedParameter>,
    /// The fitted lags (refused channels at 0) with the compensation's filter.
    pub lag: crate::SensorLag,
    pub iterations: usize,
    /// Blocks compared.
    pub blocks: usize,
    /// RMS of the detrended block means of measured minus modelled reading, over their
    /// noise, with no lag in the model and with the fitted ones (about 1: noise only).
    pub rms_before: f64,
    pub rms_after: f64,
    /// The datasheet lags weighed in ([`LagIdentification::with_datasheet`]).
    pub datasheet: Vec<LagWeighed>,
}

/// The HEX temperatures (T_h_out, T_c_out) as the model has them, simulated from the
/// start of the recording with the stack temperature, the speeds, the current and the
/// commands as measured (none of those lags) and the design's disturbances: what the
/// thermocouples would read without lag (up to an offset the detrending removes).
fn simulated_hex(
    plant: &TmsPlant,
    disc: tms_plant::Discretisation,
    d0: &Vector2,
    rec: &[(Vector6, Vector2)],
) -> Vec<[f64; 2]> {
    let mut out = Vec::with_capacity(rec.len());
    let Some((y0, _)) = rec.first() else {
        return out;
    };
    let mut hex = [y0[1], y0[2]];
    out.push(hex);
    for w in rec.windows(2) {
        let (y, u) = &w[0];
        let mut z = *y;
        z[1] = hex[0];
        z[2] = hex[1];
        let x = plant.step_by(disc, &z, u, d0, &Vector4::zeros());
        hex = [x[1], x[2]];
        if !hex.iter().all(|v| v.is_finite()) {
            // The model left its domain: start again from the measurement.
            hex = [w[1].0[1], w[1].0[2]];
        }
        out.push(hex);
    }
    out
}

/// Detrended block means of measured minus modelled reading of each lag channel, the
/// model's HEX temperatures `sim` read through lags `tau` [s] (per LAG_CHANNELS), each
/// divided by `scale` (or raw when None).
fn lag_comparison(
    rec: &[(Vector6, Vector2)],
    sim: &[[f64; 2]],
    tau: &[f64; 2],
    t_s: f64,
    scale: Option<&[f64; 2]>,
) -> Vec<[f64; 2]> {
    let n_b = tms_plant::samples_in(LAG_BLOCK_S, t_s).max(1);
    let a = tau.map(|t| if t > 0.0 { (-t_s / t).exp() } else { 0.0 });
    let mut read = sim.first().copied().unwrap_or([0.0; 2]);
    let mut means: Vec<[f64; 2]> = Vec::with_capacity(rec.len() / n_b + 1);
    let mut sum = [0.0; 2];
    for (k, ((y, _), x)) in rec.iter().zip(sim).enumerate() {
        for i in 0..2 {
            read[i] = a[i] * read[i] + (1.0 - a[i]) * x[i];
            sum[i] += y[LAG_CHANNELS[i]] - read[i];
        }
        if (k + 1) % n_b == 0 {
            means.push(sum.map(|v| v / n_b as f64));
            sum = [0.0; 2];
        }
    }
    let d = LAG_DETREND_BLOCKS;
    let n = means.len();
    // The first blocks hold the simulation's and the lags' start: left out.
    (d.max(20)..n.saturating_sub(d))
        .map(|b| {
            std::array::from_fn(|i| {
                let around = (b - d..=b + d)
                    .filter(|&c| c != b)
                    .map(|c| means[c][i])
                    .sum::<f64>()
                    / (2 * d) as f64;
                (means[b][i] - around) / scale.map_or(1.0, |s| s[i])
            })
        })
        .collect()
}

/// Fits the first-order lag of each HEX thermocouple ([`LAG_CHANNELS`]) on the healthy
/// recording `rec` at plant parameters `params` (the identified ones), for a
/// compensation with filter `filter_s`: output error, no differentiation. The model's
/// HEX temperatures are simulated from the measured stack temperature, speeds and
/// commands ([`simulated_hex`]), read through candidate lags, and the lags moved by
/// Gauss-Newton until the detrended block means ([`LAG_BLOCK_S`], the +-1 s mean taken
/// off) of measured minus modelled reading are closest to noise (each channel over its
/// noise level, measured once with no lag). The measurement noise enters only the
/// comparison, not the model, so the fit is not pulled by it. A lag shows in the first
/// second of every HEX transient (command steps, heat steps); the least pinned lag above
/// `max_relative_sigma` (or not above zero) is refused, its channel left uncompensated,
/// and the other refitted. T_fc's lag is not fitted ([`LAG_UNFITTED`]).
pub fn identify_lags(
    params: &PlantParams,
    op: &OperatingPoint,
    cfg: &ObserverConfig,
    rec: &[(Vector6, Vector2)],
    filter_s: f64,
    max_relative_sigma: f64,
    mut progress: impl FnMut(&str),
) -> Result<LagIdentification, IdentifyError> {
    let (plant, disc, d0) = lag_fit_model(params, op, cfg, rec, filter_s)?;
    progress("fitting the HEX thermocouple lags (model's HEX temperatures read through lags)");
    let sim = simulated_hex(&plant, disc, &d0, rec);
    let t_s = params.t_s;
    let raw0 = lag_comparison(rec, &sim, &[0.0; 2], t_s, None);
    let cmp = LagComparison {
        rec,
        sim: &sim,
        t_s,
        scale: block_noise_levels(&raw0),
    };
    let rms_before = rms(&cmp.residual(&[0.0; 2]));
    let mut refused: Vec<RefusedParameter> = LAG_UNFITTED
        .iter()
        .map(|&(c, needs)| RefusedParameter {
            key: LAG_KEYS[c],
            value: 0.0,
            sigma: f64::INFINITY,
            needs,
        })
        .collect();
    // Indices into LAG_CHANNELS still fitted, their lags; refused ones stay at 0.
    let mut chs: Vec<usize> = vec![0, 1];
    let mut tau = [0.2; 2];
    let mut iterations = 0;
    let done =
        |fitted: Vec<FittedParameter>, lag_s, refused, iterations, rms_after| LagIdentification {
            fitted,
            refused,
            lag: crate::SensorLag {
                lag_s,
                filter_s,
                compensate: true,
            },
            iterations,
            blocks: raw0.len(),
            rms_before,
            rms_after,
            datasheet: Vec::new(),
        };
    loop {
        if chs.is_empty() {
            return Ok(done(Vec::new(), [0.0; 6], refused, iterations, rms_before));
        }
        let (fit, sig) = cmp.fit(&chs, &tau)?;
        iterations += fit.iterations;
        let rel: Vec<f64> = fit
            .s
            .iter()
            .zip(&sig)
            .map(|(t, s)| if *t > 0.0 { s / t } else { f64::INFINITY })
            .collect();
        let Some(a) = least_pinned(&rel, max_relative_sigma) else {
            let (fitted, lag_s) = fitted_lags(&chs, &fit.s, &sig);
            return Ok(done(fitted, lag_s, refused, iterations, rms(&fit.e)));
        };
        let c = LAG_CHANNELS[chs[a]];
        refused.push(RefusedParameter {
            key: LAG_KEYS[c],
            value: fit.s[a],
            sigma: sig[a],
            needs: LAG_NEEDS,
        });
        progress(&format!(
            "the {} sensor's lag is not pinned by this recording ({:.3} +- {:.3} s): not compensated",
            tms_plant::CHANNELS[c],
            fit.s[a],
            sig[a]
        ));
        for (b, &i) in chs.iter().enumerate() {
            tau[i] = fit.s[b];
        }
        tau[chs[a]] = 0.0;
        chs.remove(a);
    }
}

/// The checks of [`identify_lags`] and the model it simulates: the plant at the
/// identified parameters, its discretisation and the design's disturbances.
fn lag_fit_model(
    params: &PlantParams,
    op: &OperatingPoint,
    cfg: &ObserverConfig,
    rec: &[(Vector6, Vector2)],
    filter_s: f64,
) -> Result<(TmsPlant, tms_plant::Discretisation, Vector2), IdentifyError> {
    let n_b = tms_plant::samples_in(LAG_BLOCK_S, params.t_s).max(1);
    let need = (2 * LAG_DETREND_BLOCKS + 30) * n_b;
    if rec.len() < need {
        return Err(IdentifyError::TooShort {
            have: rec.len(),
            need,
        });
    }
    if !(filter_s.is_finite() && (0.0..crate::lead::MAX_LAG_S).contains(&filter_s)) {
        return Err(IdentifyError::Plant {
            at: format!("filter_s = {filter_s}"),
            why: "the compensation's filter must be finite and >= 0 [s]".into(),
        });
    }
    let plant = TmsPlant::new(params.clone()).map_err(|e| IdentifyError::Plant {
        at: "the identified parameters".into(),
        why: e.to_string(),
    })?;
    let disc = cfg
        .discretisation(params.t_s)
        .map_err(|source| IdentifyError::Design {
            at: "the identified parameters".into(),
            source,
        })?;
    Ok((plant, disc, Vector2::from(op.d0_w)))
}

/// Each lag channel's noise level in the block comparison with no lag: the robust
/// spread (MAD / 0.6745) of its detrended block means (1 where it is zero).
fn block_noise_levels(raw0: &[[f64; 2]]) -> [f64; 2] {
    std::array::from_fn(|i| {
        let mut a: Vec<f64> = raw0.iter().map(|b| b[i].abs()).collect();
        a.sort_by(f64::total_cmp);
        let s = a.get(a.len() / 2).copied().unwrap_or(0.0) / 0.6745;
        if s > 0.0 && s.is_finite() {
            s
        } else {
            1.0
        }
    })
}

fn rms(e: &DVector<f64>) -> f64 {
    (e.norm_squared() / e.len().max(1) as f64).sqrt()
}

/// The output-error comparison a lag fit minimises: measured minus modelled HEX
/// readings ([`lag_comparison`]), each channel over its noise level.
struct LagComparison<'a> {
    rec: &'a [(Vector6, Vector2)],
    sim: &'a [[f64; 2]],
    t_s: f64,
    scale: [f64; 2],
}

impl LagComparison<'_> {
    /// The scaled comparison of both channels, flattened, at lags `tau`.
    fn residual(&self, tau: &[f64; 2]) -> DVector<f64> {
        let m = lag_comparison(self.rec, self.sim, tau, self.t_s, Some(&self.scale));
        DVector::from_iterator(m.len() * 2, m.iter().flat_map(|b| b.iter().copied()))
    }

    /// Gauss-Newton on the lags of channels `chs` (the others at 0) from `tau`, and each
    /// fitted lag's standard deviation.
    fn fit(&self, chs: &[usize], tau: &[f64; 2]) -> Result<(Fit, Vec<f64>), IdentifyError> {
        let with = |s: &[f64]| -> [f64; 2] {
            let mut t = [0.0; 2];
            for (&i, v) in chs.iter().zip(s) {
                t[i] = v.max(0.0);
            }
            t
        };
        let residual =
            |s: &[f64]| -> Result<DVector<f64>, IdentifyError> { Ok(self.residual(&with(s))) };
        let s0: Vec<f64> = chs.iter().map(|&i| tau[i]).collect();
        let e0 = residual(&s0)?;
        let fit = gauss_newton_from(s0, e0, [0.0, crate::lead::MAX_LAG_S], residual)?;
        let sig: Vec<f64> = relative_sigmas(&fit, Some(LAG_FIT_ROWS))
            .iter()
            .zip(&fit.s)
            .map(|(r, v)| r * v.abs().max(1e-12))
            .collect();
        Ok((fit, sig))
    }
}

/// The pinned lags of channels `chs` as fitted parameters, and as a per-channel array.
fn fitted_lags(chs: &[usize], s: &[f64], sig: &[f64]) -> (Vec<FittedParameter>, [f64; 6]) {
    let mut lag_s = [0.0; 6];
    let fitted = chs
        .iter()
        .enumerate()
        .map(|(a, &i)| {
            let c = LAG_CHANNELS[i];
            lag_s[c] = s[a];
            FittedParameter {
                key: LAG_KEYS[c],
                nominal: 0.0,
                value: s[a],
                sigma: sig[a],
            }
        })
        .collect();
    (fitted, lag_s)
}

/// A sensor's lag as its datasheet (or a bench test) gives it: the recording's fit is
/// weighed against it ([`LagIdentification::with_datasheet`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LagDatasheet {
    /// The channel ([`tms_plant::CHANNELS`]).
    pub channel: usize,
    pub lag_s: f64,
    /// One standard deviation [s]; 0: the lag is known exactly and the recording is not
    /// asked.
    pub sigma_s: f64,
}

impl std::str::FromStr for LagDatasheet {
    type Err = String;

    /// `CHANNEL=LAG` (known exactly) or `CHANNEL=LAG+-SIGMA` (also `±`), in seconds:
    /// `T_h_out=0.5+-0.05`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (name, value) = s
            .split_once('=')
            .ok_or_else(|| format!("`{s}`: expected CHANNEL=LAG or CHANNEL=LAG+-SIGMA [s]"))?;
        let channel = tms_plant::CHANNELS
            .iter()
            .position(|c| *c == name.trim())
            .ok_or_else(|| {
                format!(
                    "`{s}`: unknown channel `{}` (one of {})",
                    name.trim(),
                    tms_plant::CHANNELS.join(", ")
                )
            })?;
        if !LAG_CHANNELS.contains(&channel) {
            return Err(format!(
                "`{s}`: only the HEX thermocouples' lags are fitted and compensated ({})",
                LAG_CHANNELS.map(|c| tms_plant::CHANNELS[c]).join(", ")
            ));
        }
        let (lag, sigma) = match value.split_once("+-").or_else(|| value.split_once('±')) {
            Some((l, sg)) => (l, Some(sg)),
            None => (value, None),
        };
        let number = |t: &str, what: &str| -> Result<f64, String> {
            t.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(|| {
                    format!(
                        "`{s}`: the {what} `{}` is not a number of seconds >= 0",
                        t.trim()
                    )
                })
        };
        let lag_s = number(lag, "lag")?;
        if lag_s == 0.0 {
            return Err(format!(
                "`{s}`: a lag must be above 0 s (a sensor without lag needs no entry)"
            ));
        }
        if lag_s > crate::lead::MAX_LAG_S {
            return Err(format!(
                "`{s}`: a lag of {lag_s} s is beyond the {} s the compensation leads",
                crate::lead::MAX_LAG_S
            ));
        }
        let sigma_s = sigma.map_or(Ok(0.0), |t| number(t, "standard deviation"))?;
        Ok(Self {
            channel,
            lag_s,
            sigma_s,
        })
    }
}

/// How one datasheet lag and the recording's estimate were weighed together.
#[derive(Debug, Clone, PartialEq)]
pub struct LagWeighed {
    pub datasheet: LagDatasheet,
    /// The recording's estimate and its standard deviation (None: the channel is not
    /// fitted, or the recording does not move it, or the datasheet's lag is exact).
    pub recording: Option<[f64; 2]>,
    /// The two combined (inverse-variance weights): the value used, and its sigma.
    pub combined: [f64; 2],
    /// How many combined standard deviations apart the two are (0 without a recording
    /// estimate): past 3, more than their spreads explain (the fit also takes up the
    /// model's own HEX timing, or the datasheet is not this sensor's).
    pub disagreement_sigmas: f64,
}

impl LagWeighed {
    /// The lag's key in reports ([`LAG_KEYS`]).
    pub fn key(&self) -> &'static str {
        LAG_KEYS[self.datasheet.channel]
    }
}

impl LagIdentification {
    /// Each datasheet lag weighed with the recording's estimate of it (fitted or refused):
    /// inverse-variance weights, which is the fit with the datasheet as a Gaussian prior
    /// while the two channels' residuals stay separate (each reads its own lag). Why:
    /// 10 minutes of flight leave T_h_out's lag at +-0.08-0.24 s on the reference rig, with
    /// estimates scattered from 0.29 to 1.13 s for a 0.5 s sensor, while a datasheet or a
    /// bench step test of the sensor gives it directly. The combined lag is pinned
    /// (compensated as fitted) when its relative sigma is within `max_relative_sigma`, else
    /// refused with the combined estimate.
    pub fn with_datasheet(mut self, sheets: &[LagDatasheet], max_relative_sigma: f64) -> Self {
        for d in sheets {
            let key = LAG_KEYS[d.channel];
            let recording = self
                .fitted
                .iter()
                .map(|p| (p.key, p.value, p.sigma))
                .chain(self.refused.iter().map(|r| (r.key, r.value, r.sigma)))
                .find(|(k, _, _)| *k == key)
                .filter(|(_, v, sg)| v.is_finite() && sg.is_finite() && *sg > 0.0)
                .map(|(_, v, sg)| [v, sg])
                .filter(|_| d.sigma_s > 0.0);
            let combined = match recording {
                Some([v, sg]) => {
                    let (wr, wd) = (sg.powi(-2), d.sigma_s.powi(-2));
                    [(wr * v + wd * d.lag_s) / (wr + wd), (wr + wd).powf(-0.5)]
                }
                None => [d.lag_s, d.sigma_s],
            };
            let disagreement_sigmas = recording.map_or(0.0, |[v, sg]| {
                (v - d.lag_s).abs() / (sg * sg + d.sigma_s * d.sigma_s).sqrt()
            });
            let needs = self
                .refused
                .iter()
                .find(|r| r.key == key)
                .map_or(LAG_NEEDS, |r| r.needs);
            self.fitted.retain(|p| p.key != key);
            self.refused.retain(|r| r.key != key);
            let [value, sigma] = combined;
            if value > 0.0 && sigma <= max_relative_sigma * value {
                self.fitted.push(FittedParameter {
                    key,
                    nominal: 0.0,
                    value,
                    sigma,
                });
                self.lag.lag_s[d.channel] = value;
            } else {
                self.refused.push(RefusedParameter {
                    key,
                    value,
                    sigma,
                    needs,
                });
                self.lag.lag_s[d.channel] = 0.0;
            }
            self.datasheet.push(LagWeighed {
                datasheet: *d,
                recording,
                combined,
                disagreement_sigmas,
            });
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-parameter fit of an offset (every row's Jacobian 1) to errors `e`, two rows
    /// per block.
    fn offset_fit(e: Vec<f64>) -> Fit {
        let rows = e.len();
        let jac = DMatrix::<f64>::from_element(rows, 1, 1.0);
        Fit {
            s: vec![1.0],
            e: DVector::from_vec(e),
            jtj: jac.transpose() * &jac,
            jac,
            iterations: 1,
        }
    }

    /// Gaussian-ish errors from a fixed xorshift (sum of four uniforms), AR(1) with `rho`
    /// from block to block (both rows of a block alike).
    fn errors(blocks: usize, rho: f64) -> Vec<f64> {
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut uniform = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut a = 0.0;
        let mut e = Vec::with_capacity(2 * blocks);
        for _ in 0..blocks {
            let w: f64 = (0..4).map(|_| uniform()).sum();
            a = rho * a + w;
            e.push(a + 0.1 * uniform());
            e.push(a + 0.1 * uniform());
        }
        e
    }

    #[test]
    fn correlated_block_errors_widen_a_parameter_sigma_and_white_ones_do_not() {
        let c = Correlation {
            rows_per_block: 2,
            lags: 20,
        };
        let white = offset_fit(errors(4000, 0.0));
        let [plain, sandwich] = [None, Some(c)].map(|c| relative_sigmas(&white, c)[0]);
        // The two rows of a block share their error: the sandwich sees that, the
        // white figure treats them as independent (about sqrt(2) apart).
        assert!(
            sandwich > 1.2 * plain && sandwich < 1.7 * plain,
            "{sandwich} {plain}"
        );
        // AR(1) 0.8 from block to block: the mean's variance is (1 + rho) / (1 - rho) = 9
        // times the independent one's (a 20-block Bartlett window recovers most of it).
        let slow = offset_fit(errors(4000, 0.8));
        let [plain, sandwich] = [None, Some(c)].map(|c| relative_sigmas(&slow, c)[0]);
        let ratio = sandwich / plain;
        assert!(ratio > 3.0 && ratio < 4.6, "{ratio}");
        // Never below the white figure.
        let c1 = Correlation {
            rows_per_block: 1,
            lags: 0,
        };
        let [plain, sandwich] = [None, Some(c1)].map(|c| relative_sigmas(&white, c)[0]);
        assert!(sandwich >= plain);
    }

    #[test]
    fn keys_are_identifiable_and_named_once() {
        let keys = |k: &[&str]| k.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(parse_keys(&keys(&["ua_w_per_k"])).unwrap(), ["ua_w_per_k"]);
        assert!(matches!(
            parse_keys(&keys(&["c_fan"])),
            Err(IdentifyError::UnknownParameter(_))
        ));
        assert!(matches!(
            parse_keys(&keys(&["ua_w_per_k", "ua_w_per_k"])),
            Err(IdentifyError::Duplicate(_))
        ));
    }

    #[test]
    fn the_block_scale_is_the_noise_of_a_block_mean() {
        // Alternating +-1 around a level: neighbours differ by 2, so sigma = 2 / 1.349.
        let m: Vec<[f64; 4]> = (0..101)
            .map(|i| {
                let x = if i % 2 == 0 { 1.0 } else { -1.0 };
                [x, 3.0 + x, 0.0, 1e-3 * x]
            })
            .collect();
        let s = block_noise(&m);
        assert!((s[0] - 2.0 / 1.349).abs() < 1e-12);
        assert!((s[1] - s[0]).abs() < 1e-12, "a level does not count");
        assert_eq!(s[2], 1.0, "no spread: unit scale");
        assert!((s[3] - 2e-3 / 1.349).abs() < 1e-15);
    }

    #[test]
    fn gauss_newton_finds_the_zero_of_a_linear_residual() {
        // residual(s) = A (s - s*), s* = (1.1, 0.9).
        let target = [1.1, 0.9];
        let residual = |s: &[f64]| -> Result<DVector<f64>, IdentifyError> {
            let (a, b) = (s[0] - target[0], s[1] - target[1]);
            Ok(DVector::from_vec(vec![a + b, a - b, 2.0 * a]))
        };
        let e0 = residual(&[1.0, 1.0]).unwrap();
        let fit = gauss_newton(2, e0, residual).unwrap();
        assert!((fit.s[0] - 1.1).abs() < 1e-9 && (fit.s[1] - 0.9).abs() < 1e-9);
        assert!(fit.e.norm() < 1e-9);
    }

    /// T_h_out refused at 0.29 +- 0.08 s, T_c_out fitted at 0.38 +- 0.02 s: the reference
    /// rig's 1000 Hz recording of seed 7.
    fn reference_lags() -> LagIdentification {
        let mut lag_s = [0.0; 6];
        lag_s[2] = 0.38;
        LagIdentification {
            fitted: vec![FittedParameter {
                key: LAG_KEYS[2],
                nominal: 0.0,
                value: 0.38,
                sigma: 0.02,
            }],
            refused: vec![RefusedParameter {
                key: LAG_KEYS[1],
                value: 0.29,
                sigma: 0.08,
                needs: LAG_NEEDS,
            }],
            lag: crate::SensorLag {
                lag_s,
                filter_s: 0.1,
                compensate: true,
            },
            iterations: 1,
            blocks: 100,
            rms_before: 2.0,
            rms_after: 1.0,
            datasheet: Vec::new(),
        }
    }

    #[test]
    fn a_datasheet_lag_is_weighed_with_the_recordings_and_pins_a_refused_one() {
        let sheet = |s: &str| -> LagDatasheet { s.parse().unwrap() };
        let l = reference_lags().with_datasheet(&[sheet("T_h_out=0.5+-0.05")], 0.1);
        // Inverse variances: (0.29 / 0.0064 + 0.5 / 0.0025) / (1 / 0.0064 + 1 / 0.0025).
        let (w_r, w_d) = (1.0 / 0.0064, 1.0 / 0.0025);
        let v = (0.29 * w_r + 0.5 * w_d) / (w_r + w_d);
        let p = l.fitted.iter().find(|p| p.key == LAG_KEYS[1]).unwrap();
        assert!((p.value - v).abs() < 1e-12 && (p.sigma - (w_r + w_d).powf(-0.5)).abs() < 1e-12);
        assert_eq!(l.lag.lag_s[1], p.value, "compensated as fitted");
        assert!(l.refused.iter().all(|r| r.key != LAG_KEYS[1]));
        let w = &l.datasheet[0];
        assert_eq!(w.recording, Some([0.29, 0.08]));
        assert!((w.disagreement_sigmas - 0.21 / (0.0064f64 + 0.0025).sqrt()).abs() < 1e-12);
        // T_c_out untouched.
        assert_eq!(l.lag.lag_s[2], 0.38);

        // A loose datasheet leaves it refused, at the combined estimate (not compensated).
        let l = reference_lags().with_datasheet(&[sheet("T_h_out=0.5±0.2")], 0.1);
        let r = l.refused.iter().find(|r| r.key == LAG_KEYS[1]).unwrap();
        assert!(r.value > 0.29 && r.value < 0.5 && r.sigma < 0.08, "{r:?}");
        assert_eq!(l.lag.lag_s[1], 0.0);

        // Exact: the recording is not asked.
        let l = reference_lags().with_datasheet(&[sheet("T_h_out=0.45")], 0.1);
        assert_eq!(l.lag.lag_s[1], 0.45);
        assert_eq!(l.datasheet[0].recording, None);
        assert_eq!(l.datasheet[0].combined, [0.45, 0.0]);
        // A channel the recording does not estimate takes the datasheet alone.
        let mut l = reference_lags();
        l.refused[0].sigma = f64::INFINITY;
        let l = l.with_datasheet(&[sheet("T_h_out = 0.45+-0.02")], 0.1);
        assert_eq!((l.lag.lag_s[1], l.datasheet[0].recording), (0.45, None));
    }

    #[test]
    fn a_datasheet_lag_that_is_not_one_is_refused_with_its_text() {
        for (text, says) in [
            ("T_h_out", "expected CHANNEL=LAG"),
            ("T_hot=0.5", "unknown channel `T_hot`"),
            ("T_h_out=fast", "the lag `fast`"),
            ("T_h_out=0.5+-", "the standard deviation ``"),
            ("T_h_out=-0.5", "the lag `-0.5`"),
            ("T_h_out=0", "above 0 s"),
            ("T_h_out=90", "beyond"),
            ("T_fc=0.8+-0.1", "only the HEX thermocouples' lags"),
            ("w_fan=0.2", "(T_h_out, T_c_out)"),
        ] {
            let e = text.parse::<LagDatasheet>().unwrap_err();
            assert!(e.contains(says) && e.contains(text), "{text}: {e}");
        }
    }
}
