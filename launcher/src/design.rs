//! `launcher design`: the linearisation and the observer bank, with its checks.

use anyhow::Result;
use serde_json::{json, Value};
use std::fmt::Write;
use std::path::PathBuf;
use tms_config::Setup;
use tms_observer::ObserverBank;
use tms_plant::nalgebra::SMatrix;
use tms_plant::{CHANNELS, CHANNEL_UNITS};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// TOML configuration (plant, operating point, observer, detection, scenario).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

fn rows<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Value {
    Value::from(
        (0..R)
            .map(|i| (0..C).map(|j| m[(i, j)]).collect::<Vec<f64>>())
            .collect::<Vec<_>>(),
    )
}

pub fn to_json(s: &Setup) -> Value {
    let d = &s.design;
    let lin = &d.lin;
    let evaluation = ObserverBank::new(&s.plant, d.clone()).evaluation();
    let observers: Vec<Value> = d
        .observers
        .iter()
        .map(|o| {
            json!({
                "fault": o.fault.number(),
                "name": o.fault.name(),
                "symbol": o.fault.symbol(),
                "W": o.w.iter().copied().collect::<Vec<f64>>(),
                "decoupling_ok": o.decoupling_ok,
                "rank_E_rem": o.rank_e_rem,
                "rank_C_E_rem": o.rank_c_e_rem,
                "decoupling_residual": o.decoupling_residual,
                "lambda": o.lambda,
                "F_eigenvalues": o.f_eigenvalues.iter().map(|e| [e.re, e.im]).collect::<Vec<_>>(),
                "target_sensitivity": o.target_sensitivity,
                "cross_sensitivity": o.cross_sensitivity,
            })
        })
        .collect();
    let h = s.plant.clone();
    let (mdot_h, mdot_air) = (
        h.p.rho_coolant * h.p.k_q * lin.x0[3],
        h.p.c_fan * lin.x0[5].max(0.0).powf(h.p.n_fan),
    );
    json!({
        "observer_form": d.form.name(),
        "evaluation": format!("{evaluation:?}").to_lowercase(),
        "discretisation": lin.discretisation.name(),
        "schedule": match d.schedule {
            tms_observer::Schedule::Fixed => "fixed".to_string(),
            tms_observer::Schedule::Measured => format!("measured, every {} samples", d.schedule_every),
        },
        "t_s": s.plant.p.t_s,
        "channels": CHANNELS,
        "units": CHANNEL_UNITS,
        "x0": lin.x0.iter().copied().collect::<Vec<f64>>(),
        "u0": lin.u0.iter().copied().collect::<Vec<f64>>(),
        "d0": lin.d0.iter().copied().collect::<Vec<f64>>(),
        "mdot_h": mdot_h,
        "mdot_air": mdot_air,
        "A": rows(&lin.a),
        "B": rows(&lin.b),
        "E_d": rows(&lin.e_d),
        "E_f": rows(&lin.e_f),
        "C": rows(&d.c),
        "observers": observers,
    })
}

fn matrix_text<const R: usize, const C: usize>(
    out: &mut String,
    name: &str,
    m: &SMatrix<f64, R, C>,
) {
    let _ = writeln!(out, "{name} =");
    for i in 0..R {
        let row: Vec<String> = (0..C).map(|j| format!("{:>12.5e}", m[(i, j)])).collect();
        let _ = writeln!(out, "  [{}]", row.join(" "));
    }
}

pub fn text(s: &Setup) -> String {
    let v = to_json(s);
    let d = &s.design;
    let lin = &d.lin;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Operating point (take-off): u0 = [{}, {}], d0 = [{} W, {} W]",
        lin.u0[0], lin.u0[1], lin.d0[0], lin.d0[1]
    );
    let _ = writeln!(out, "Equilibrium x0 (Newton, g(x0, u0, d0, 0) = x0):");
    for i in 0..6 {
        let _ = writeln!(
            out,
            "  {:<8} {:>14.6} {}",
            CHANNELS[i], lin.x0[i], CHANNEL_UNITS[i]
        );
    }
    let _ = writeln!(
        out,
        "  mdot_h = {:.4} kg/s, mdot_air = {:.4} kg/s",
        v["mdot_h"].as_f64().unwrap_or(f64::NAN),
        v["mdot_air"].as_f64().unwrap_or(f64::NAN)
    );
    let _ = writeln!(
        out,
        "\nDiscrete linearisation at t_s = {} s:",
        s.plant.p.t_s
    );
    matrix_text(&mut out, "A", &lin.a);
    matrix_text(&mut out, "B", &lin.b);
    matrix_text(&mut out, "E_d", &lin.e_d);
    matrix_text(&mut out, "E_f", &lin.e_f);
    let _ = writeln!(
        out,
        "\nObserver bank: form {}, F_j = lambda_j I with lambda = [{}], evaluation {}, map g {}, W_j {}",
        d.form.name(),
        d.lambdas().map(|l| format!("{l:.10}")).join(", "),
        v["evaluation"].as_str().unwrap_or("?"),
        v["discretisation"].as_str().unwrap_or("?"),
        v["schedule"].as_str().unwrap_or("?")
    );
    for o in &d.observers {
        let _ = writeln!(
            out,
            "\nObserver {} ({}, {}):",
            o.fault.number(),
            o.fault.name(),
            o.fault.symbol()
        );
        let _ = writeln!(
            out,
            "  decoupling: rank(C E_rem) = {} = rank(E_rem) = {}, max |W C E_rem| (normalised) = {:.2e} -> {}",
            o.rank_c_e_rem,
            o.rank_e_rem,
            o.decoupling_residual,
            if o.decoupling_ok { "ok" } else { "FAILED" }
        );
        let eig: Vec<String> = o
            .f_eigenvalues
            .iter()
            .map(|e| {
                if e.im == 0.0 {
                    format!("{:.6}", e.re)
                } else {
                    format!("{:.6}{:+.6}i", e.re, e.im)
                }
            })
            .collect();
        let _ = writeln!(out, "  eig(F) = [{}]", eig.join(", "));
        let w: Vec<String> = o.w.iter().map(|x| format!("{x:.6}")).collect();
        let _ = writeln!(out, "  W = [{}]", w.join(", "));
        let _ = writeln!(
            out,
            "  target sensitivity W C E_f(:,{}) = {:.6e}",
            o.fault.number(),
            o.target_sensitivity
        );
        let c: Vec<String> = o
            .cross_sensitivity
            .iter()
            .map(|x| format!("{x:.3e}"))
            .collect();
        let _ = writeln!(out, "  W C E_f(:, 1..4) = [{}]", c.join(", "));
    }
    out
}

pub fn run(args: Args) -> Result<()> {
    let setup = crate::common::load_setup(args.config.as_deref())?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&to_json(&setup))?);
    } else {
        print!("{}", text(&setup));
    }
    Ok(())
}
