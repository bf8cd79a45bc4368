//! `DIR/commissioning.html`: what commissioning fitted, refused, chose and predicted, with
//! its two figures embedded (the page is self-contained; the PNG and SVG files stay
//! beside it).

use anyhow::{Context, Result};
use base64::Engine;
use std::path::Path;
use tms_evaluation::commission::schedule_name;
use tms_evaluation::{CommissionOptions, Commissioning};

/// The page's text as markdown: the tables of the summary and what each stage measured.
fn markdown(c: &Commissioning, o: &CommissionOptions) -> String {
    let mut s = format!(
        "# Commissioning of {}\n\n{} samples at {:.1} Hz. Fitted on t = {:.1}..{:.1} s; validated on t = {:.1}..{:.1} s, which no fit has seen.\n\n",
        c.source,
        c.samples,
        1.0 / c.t_s,
        c.fit_span_s[0],
        c.fit_span_s[1],
        c.holdout_span_s[0],
        c.holdout_span_s[1]
    );
    s.push_str(&format!(
        "## Plant parameters\n\n{} iterations over {} blocks; RMS of the normalised block means {:.2} before, {:.2} after.\n\n",
        c.identification.fit.iterations,
        c.identification.fit.blocks,
        c.identification.fit.rms_before,
        c.identification.fit.rms_after
    ));
    s.push_str(&crate::commission::summary(c, o));
    s.push_str("\n## Design\n\n| schedule | block-mean RMS over noise (fit part, fitted plant) |\n|---|---:|\n");
    for d in &c.designs {
        s.push_str(&format!(
            "| {} | {:.2} |\n",
            schedule_name(d.schedule),
            d.rms
        ));
    }
    let row = |name: &str, v: [f64; 4]| {
        format!(
            "| {name} | {} |\n",
            v.map(|x| format!("{x:.2}")).join(" | ")
        )
    };
    s.push_str("\n## What each stage explains\n\nRMS of each observer's block means (median removed) over their noise level; 1 would be noise alone.\n\n| part, model | obs 1 | obs 2 | obs 3 | obs 4 |\n|---|---:|---:|---:|---:|\n");
    s.push_str(&row("fit, design", c.fit.design));
    s.push_str(&row("fit, identified", c.fit.identified));
    s.push_str(&row("fit, + transient model", c.fit.with_transient));
    s.push_str(&row("held out, design", c.holdout_fit.design));
    s.push_str(&row("held out, identified", c.holdout_fit.identified));
    s.push_str(&row(
        "held out, + transient model",
        c.holdout_fit.with_transient,
    ));
    s.push_str(&format!(
        "\nWhitening poles {:?}. Size-estimate band added for the model's error (`[observer] size_uncertainty`, 99.7 % of healthy held-out estimates): {}.\n\n",
        c.lambda,
        c.size_uncertainty.map(|v| format!("{v:.3}")).join(", ")
    ));
    s.push_str("## The envelope commissioned\n\nThe fit part's 1st to 99th percentile of each channel. Validation and thresholds say nothing of operation outside it: commission again on a recording that covers it.\n\n| channel | from | to |\n|---|---:|---:|\n");
    for (name, [lo, hi]) in tms_evaluation::commission::CHANNEL_NAMES
        .iter()
        .zip(&c.envelope)
    {
        s.push_str(&format!("| {name} | {lo:.4} | {hi:.4} |\n"));
    }
    s.push_str(&format!(
        "\n## Predicted smallest faults\n\nThe chosen detector on the held-out data with each fault's model signature added at {} onsets; per fault the smallest size isolated (its own observer raises first, within the time allowed) at the median onset and at 95 % of them, the onsets where even the Table 2 size is not seen (and the commands there), and those where the Table 2 size is isolated within 1 s.\n\n| fault | median onset | 95 % of onsets | blind onsets | Table 2 within 1 s |\n|---|---:|---:|---:|---:|\n",
        c.chosen().predicted_mdf[0].onsets
    ));
    for (f, m) in tms_plant::Fault::ALL.iter().zip(&c.chosen().predicted_mdf) {
        let v = |x: Option<f64>| x.map_or("> Table 2".into(), |x| format!("{x:.2e}"));
        s.push_str(&format!(
            "| {} | {} | {} | {} of {}{} | {} of {} |\n",
            f.name(),
            v(m.median),
            v(m.at_rate),
            m.blind_onsets,
            m.onsets,
            m.blind_commands
                .map(|u| format!(" ({})", crate::commission::commands_text(u)))
                .unwrap_or_default(),
            m.fast_onsets,
            m.onsets
        ));
    }
    s.push_str(&format!("\nEach linear threshold is at least {}x its statistic's peak over the fit part; a candidate holds when it raises nothing on either part and every held-out peak stays {}x below its threshold.\n", o.margin, o.validation_margin));
    s
}

/// Writes the figures into `dir` and returns the page.
pub fn html(dir: &Path, c: &Commissioning, o: &CommissionOptions) -> Result<String> {
    let figures = tms_figures::write_commissioning(dir, c, o.validation_margin)
        .context("drawing the commissioning figures")?;
    let md = markdown(c, o);
    let mut body = String::new();
    pulldown_cmark::html::push_html(
        &mut body,
        pulldown_cmark::Parser::new_ext(&md, pulldown_cmark::Options::ENABLE_TABLES),
    );
    for f in &figures {
        let png = std::fs::read(&f.png).with_context(|| format!("reading {}", f.png.display()))?;
        body.push_str(&format!(
            "<figure><img style=\"max-width:100%\" alt=\"{t}\" src=\"data:image/png;base64,{}\"><figcaption>{t}</figcaption></figure>\n",
            base64::engine::general_purpose::STANDARD.encode(png),
            t = f.title
        ));
    }
    Ok(format!(
        "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>Commissioning</title><style>body{{font-family:sans-serif;max-width:1200px;margin:auto}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 6px}}</style></head><body>\n{body}</body></html>\n"
    ))
}
