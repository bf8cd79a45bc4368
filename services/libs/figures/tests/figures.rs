//! The figures from a shorter, non-default scenario: every figure is written at its size,
//! and a directory that does not exist is an I/O error naming the file.

use tms_config::Config;
use tms_evaluation::{linearisation_trace, run_campaign, trace_scenario, Case, TraceOptions};
use tms_figures::{
    write_fault_free_residuals, write_linearisation, write_sweeps, FigureError, Sweep,
};
use tms_plant::Fault;

fn short_setup() -> tms_config::Setup {
    let mut cfg = Config::default();
    cfg.scenario.duration_s = 6.0;
    cfg.scenario.heat_step_s = 2.0;
    cfg.scenario.inject_at_s = 2.0;
    cfg.setup().unwrap()
}

#[test]
fn figures_of_a_short_scenario_are_written_at_their_size() {
    let setup = short_setup();
    let dir = tempfile::tempdir().unwrap();
    let ff = trace_scenario(&setup, None, 3, TraceOptions::default());
    assert_eq!(ff.time_s.len(), 3000);
    let f5 = write_fault_free_residuals(dir.path(), &ff).unwrap();
    assert_eq!(f5.size_px, (1600, 1000));
    let lin = [linearisation_trace(
        &setup,
        tms_evaluation::Excitation::Fault(Fault::CoolantLeak, 0.5),
    )];
    let f3 = write_linearisation(dir.path(), &lin, setup.config.scenario.heat_step_w).unwrap();
    assert_eq!(f3[0].name, "fig3-linearisation-f4-coolant-leak");
    let cases = [
        Case::fault(Fault::CoolantLeak, 0.3),
        Case::fault(Fault::CoolantLeak, 0.6),
    ];
    let sweep = Sweep {
        fault: Fault::CoolantLeak,
        results: vec![run_campaign(&setup, &cases, 2, 1, false)],
    };
    let fs = write_sweeps(dir.path(), &[sweep]).unwrap();
    assert_eq!(fs.size_px, (500, 900));
    for f in [&f5, &f3[0], &fs] {
        for p in [&f.png, &f.svg] {
            let len = std::fs::metadata(p).unwrap().len();
            assert!(len > 10_000, "{}: {len} bytes", p.display());
        }
        let bytes = std::fs::read(&f.png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // IHDR: width and height, big-endian, at bytes 16..24.
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((w, h), f.size_px);
    }
}

#[test]
fn a_missing_directory_is_an_io_error_naming_the_file() {
    let setup = short_setup();
    let ff = trace_scenario(&setup, None, 3, TraceOptions::default());
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("not-there");
    match write_fault_free_residuals(&missing, &ff) {
        Err(e @ FigureError::Io { .. }) => {
            let text = e.to_string();
            assert!(text.contains("not-there"), "{text}");
        }
        other => panic!("expected an I/O error, got {other:?}"),
    }
}

#[test]
fn a_trace_without_estimates_cannot_draw_fig4() {
    let setup = short_setup();
    let ff = trace_scenario(&setup, None, 3, TraceOptions::default());
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(
        tms_figures::write_estimates(dir.path(), &ff, (1.0, 2.0)),
        Err(FigureError::NoData(_))
    ));
}
