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
use tms_plant::{OperatingPoint, PlantParams, TmsPlant, Vector2, Vector6, IDENTIFIABLE};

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
    #[error("{key} is not identifiable from this recording: fitted {value:.6e} +- {sigma:.2e} (more than {MAX_RELATIVE_SIGMA} relative); the HEX coolant mass needs strong, repeated coolant-flow steps to be seen; leave {key} out")]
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
    /// One standard deviation, from the fit's normal matrix and residual spread.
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
fn block_scale(m: &[[f64; 4]]) -> [f64; 4] {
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

/// Where a damped Gauss-Newton ended: the scale factors, their residual, the normal
/// matrix at the last step, and the iterations taken.
struct Fit {
    s: Vec<f64>,
    e: DVector<f64>,
    jtj: DMatrix<f64>,
    iterations: usize,
}

/// Minimises |residual(s)|^2 over the scale factors s from all-ones (residual `e0`
/// there): central-difference Jacobians, the step halved until the cost falls, factors
/// kept in [0.2, 5].
fn gauss_newton(
    n: usize,
    e0: DVector<f64>,
    residual: impl Fn(&[f64]) -> Result<DVector<f64>, IdentifyError>,
) -> Result<Fit, IdentifyError> {
    let mut fit = Fit {
        s: vec![1.0; n],
        e: e0,
        jtj: DMatrix::<f64>::zeros(n, n),
        iterations: 0,
    };
    for _ in 0..12 {
        fit.iterations += 1;
        let h = 1e-4;
        let mut jac = DMatrix::<f64>::zeros(fit.e.len(), n);
        for i in 0..n {
            let (mut sp, mut sm) = (fit.s.clone(), fit.s.clone());
            sp[i] += h;
            sm[i] -= h;
            let col = (residual(&sp)? - residual(&sm)?) / (2.0 * h);
            jac.set_column(i, &col);
        }
        fit.jtj = jac.transpose() * &jac;
        let g = jac.transpose() * &fit.e;
        let Some(step) = fit.jtj.clone().cholesky().map(|c| c.solve(&(-g))) else {
            return Err(IdentifyError::NotIdentifiable);
        };
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..8 {
            let cand: Vec<f64> = fit
                .s
                .iter()
                .zip(step.iter())
                .map(|(a, b)| (a + t * b).clamp(0.2, 5.0))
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
        if !accepted || step.amax() * t < 1e-7 {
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
    let dof = (fit.e.len() as f64 - ks.len() as f64).max(1.0);
    let sigma2 = fit.e.norm_squared() / dof;
    let cov = fit
        .jtj
        .clone()
        .try_inverse()
        .ok_or(IdentifyError::NotIdentifiable)?
        * sigma2;
    let parameters: Vec<FittedParameter> = ks
        .iter()
        .enumerate()
        .map(|(i, k)| {
            let nominal_v = nominal.identifiable(k).unwrap_or(f64::NAN);
            FittedParameter {
                key: k,
                nominal: nominal_v,
                value: nominal_v * fit.s[i],
                sigma: nominal_v.abs() * cov[(i, i)].max(0.0).sqrt(),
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
    let scale = block_scale(&m0);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_identifiable_and_named_once() {
        let keys = |k: &[&str]| k.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(parse_keys(&keys(&["ua_w_per_k"])).unwrap(), ["ua_w_per_k"]);
        assert!(matches!(
            parse_keys(&keys(&["k_l"])),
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
        let s = block_scale(&m);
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
}
