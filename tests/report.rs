//! `launcher report` end to end: the real binary writes every figure (PNG and SVG), the
//! Markdown report and the self-contained HTML page; the figures are real pictures of
//! the expected size, and a directory it cannot write is a clear error.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn launcher(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_launcher"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("launcher runs")
}

/// The figures `launcher report` draws and their size in pixels.
fn expected_figures() -> BTreeMap<&'static str, (u32, u32)> {
    BTreeMap::from([
        ("fig3-linearisation-heat-step", (1600, 1200)),
        ("fig3-linearisation-f1-pump-clog", (1600, 1200)),
        ("fig3-linearisation-f2-pump-degradation", (1600, 1200)),
        ("fig3-linearisation-f3-fan-degradation", (1600, 1200)),
        ("fig3-linearisation-f4-coolant-leak", (1600, 1200)),
        ("fig4-observer-outputs", (1600, 1200)),
        ("fig5-fault-free-residuals", (1600, 1000)),
        ("fig6-decoupled-vs-plain", (1600, 1080)),
        ("fig7-fault-observer-grid", (2000, 1500)),
        ("sweeps-detection-vs-magnitude", (2000, 900)),
    ])
}

/// Decodes a PNG: its size, and how much of it is drawn (not background white) and in
/// how many distinct colours.
fn png_stats(path: &Path) -> ((u32, u32), f64, usize) {
    let file = std::fs::File::open(path).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{}: not a PNG: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size().expect("size fits")];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb, "{}", path.display());
    let px = &buf[..info.buffer_size()];
    let mut colours = BTreeSet::new();
    let mut drawn = 0usize;
    for p in px.chunks_exact(3) {
        if p != [255, 255, 255] {
            drawn += 1;
        }
        colours.insert([p[0], p[1], p[2]]);
    }
    let n = px.len() / 3;
    (
        (info.width, info.height),
        drawn as f64 / n as f64,
        colours.len(),
    )
}

#[test]
fn report_writes_every_figure_the_markdown_and_the_html() {
    let tmp = tempfile::tempdir().unwrap();
    // A directory that does not exist yet, two levels deep.
    let out_dir = tmp.path().join("new").join("report");
    let out = launcher(&[
        "report",
        "--runs",
        "3",
        "--seed",
        "4",
        "--quiet",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "launcher report failed: {stderr}");
    // --quiet and a non-terminal stderr: no progress bar drawn.
    assert!(
        !stderr.contains('\r') && !stderr.contains("\x1b["),
        "{stderr:?}"
    );

    // stdout lists the files written, one per line; nothing else is in the directory.
    let listed: BTreeSet<PathBuf> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(PathBuf::from)
        .collect();
    let on_disk: BTreeSet<PathBuf> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(listed, on_disk);
    let figures = expected_figures();
    let mut want: BTreeSet<PathBuf> = figures
        .keys()
        .flat_map(|n| {
            [
                out_dir.join(format!("{n}.png")),
                out_dir.join(format!("{n}.svg")),
            ]
        })
        .collect();
    want.insert(out_dir.join("report.md"));
    want.insert(out_dir.join("report.html"));
    assert_eq!(on_disk, want);

    for (name, &(w, h)) in &figures {
        let png = out_dir.join(format!("{name}.png"));
        let (size, drawn, colours) = png_stats(&png);
        assert_eq!(size, (w, h), "{name}.png");
        // Axes, text, lines and fills cover a real part of the picture in many colours
        // (anti-aliased text alone gives dozens); a blank or single-line image does not.
        assert!(drawn > 0.02 && drawn < 0.9, "{name}.png: {drawn:.3} drawn");
        assert!(colours > 50, "{name}.png: {colours} colours");

        let svg = std::fs::read_to_string(out_dir.join(format!("{name}.svg"))).unwrap();
        assert!(svg.len() > 20_000, "{name}.svg: {} bytes", svg.len());
        assert!(svg.contains("<svg"), "{name}.svg");
        assert!(
            svg.contains(&format!("width=\"{w}\"")) && svg.contains(&format!("height=\"{h}\"")),
            "{name}.svg has not the PNG's size"
        );
        assert!(
            svg.contains("<polyline") && svg.contains("<text"),
            "{name}.svg"
        );
    }

    let md = std::fs::read_to_string(out_dir.join("report.md")).unwrap();
    let html = std::fs::read_to_string(out_dir.join("report.html")).unwrap();
    for name in figures.keys() {
        assert!(
            md.contains(&format!("]({name}.png)")),
            "report.md lacks {name}.png"
        );
        assert!(
            html.contains(&format!("{name}.svg")),
            "report.html lacks {name}"
        );
    }
    // Every PNG is embedded in the HTML: it needs no other file to show the figures.
    assert_eq!(
        html.matches("src=\"data:image/png;base64,").count(),
        figures.len()
    );
    assert!(!html.contains(".png\""), "report.html links a PNG file");
    // The tables: Table 4 for both forms, a sweep per fault with its runs, the RMSE table.
    assert!(
        md.contains("Table 4: R = 3 runs per case, seeds 4..6"),
        "{md}"
    );
    assert!(md.contains("output-injection: detected [%]") && md.contains("linear: detected [%]"));
    for f in [
        "F1 pump-clog",
        "F2 pump-degradation",
        "F3 fan-degradation",
        "F4 coolant-leak",
    ] {
        assert!(
            md.contains(&format!("Sweep of {f}: R = 3 runs per magnitude")),
            "no sweep of {f}"
        );
    }
    assert!(md.contains("| excitation | T_fc [K]"));
    assert!(
        html.matches("<table>").count() >= 10,
        "tables rendered in the HTML"
    );
}

#[test]
fn report_into_a_directory_it_cannot_create_names_the_path() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("a-file");
    std::fs::write(&file, "not a directory").unwrap();
    let bad = file.join("report");
    let out = launcher(&[
        "report",
        "--runs",
        "1",
        "-q",
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1), "an error, not a crash");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains(bad.to_str().unwrap()), "{err}");
    assert!(out.stdout.is_empty());
}

#[test]
fn report_rejects_zero_runs() {
    let out = launcher(&["report", "--runs", "0", "-q"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--runs"));
}
