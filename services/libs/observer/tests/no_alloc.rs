//! The per-sample bank step allocates nothing (both evaluation paths, both forms):
//! counted with a global allocator wrapper in this test binary alone, on the test's own
//! thread only (the harness's threads allocate when they like).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use tms_observer::{
    BankDesign, Evaluation, ObserverBank, ObserverConfig, ObserverForm, PlainObserver,
};
use tms_plant::{OperatingPoint, PlantParams, ScenarioConfig, Simulation, TmsPlant};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Set on the measuring thread while it measures.
    static COUNTING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(std::cell::Cell::get) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn bank_step_does_not_allocate() {
    let plant = TmsPlant::new(PlantParams::default()).unwrap();
    let lin = plant.linearise(&OperatingPoint::default()).unwrap();
    let cfg = ScenarioConfig::paper();
    let samples: Vec<_> = Simulation::new(&plant, &lin, &cfg, None, 1)
        .take(2000)
        .collect();
    for form in [ObserverForm::OutputInjection, ObserverForm::Linear] {
        let ocfg = ObserverConfig {
            form,
            ..ObserverConfig::paper()
        };
        let design = BankDesign::new(&lin, plant.p.t_s, &ocfg).unwrap();
        for eval in [Evaluation::Parity, Evaluation::Matrix] {
            let mut bank = ObserverBank::with_evaluation(&plant, design.clone(), eval);
            let mut plain = PlainObserver::new(&plant, &design);
            let before = ALLOCS.load(Ordering::SeqCst);
            COUNTING.with(|c| c.set(true));
            let mut acc = 0.0;
            for m in &samples {
                acc += bank.step(&m.y, &m.u).r[0] + plain.step(&m.y, &m.u);
            }
            COUNTING.with(|c| c.set(false));
            let after = ALLOCS.load(Ordering::SeqCst);
            assert!(acc.is_finite());
            assert_eq!(after - before, 0, "{form:?} {eval:?} allocated");
        }
    }
}
