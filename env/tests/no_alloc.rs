//! A metrics-only rollout allocates nothing per tick or step: a run ten times longer makes
//! exactly as many allocations (all of them set-up). Counted with a wrapping global allocator,
//! the one place this workspace allows `unsafe`, and only on the thread that runs the rollout:
//! the test harness's own thread allocates while the test starts (about 1 run in 20 counted 4
//! allocations more in one of the two windows before this).
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use funnelbot_env::batch::runs_on_lanes;
use funnelbot_env::lanes::LANES;
use funnelbot_env::{Config, Resolved, simulate, simulate_batch};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// This thread's allocations are counted (a const `Cell` with no destructor: reading it
    /// never allocates, so the allocator may).
    static COUNTED: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTED.with(Cell::get) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards every call unchanged to the system allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// `f`'s result and the allocations this thread made while running it.
fn counting<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTED.with(|c| c.set(true));
    let out = f();
    COUNTED.with(|c| c.set(false));
    (out, ALLOCATIONS.load(Ordering::Relaxed) - before)
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations(preset: &str, duration: f64) -> usize {
    let cfg = Config::preset(preset)
        .and_then(|c| {
            c.edit(|c| {
                c.sim.duration = duration;
                c.sim.log_period = 0.0;
            })
        })
        .unwrap();
    let (rollout, n) = counting(|| simulate(&cfg));
    let m = rollout.unwrap().metrics;
    assert!(m.completed && m.breach.is_none(), "{preset}: {m:?}");
    n
}

/// A batch of lockstep rollouts (more than the lanes, so lanes are refilled): what it allocates.
fn batch_allocations(duration: f64) -> usize {
    let cfgs: Vec<Resolved> = ["bench-pcc-1khz", "paper-exp-sine-pcc", "paper-exp-sine-smc", "paper-exp-circle-fsmc"]
        .iter()
        .cycle()
        .take(2 * LANES + 3)
        .enumerate()
        .map(|(i, p)| {
            Config::preset(p)
                .and_then(|c| {
                    c.edit(|c| {
                        c.sim.duration = duration * (1.0 + 0.1 * i as f64);
                        c.sim.log_period = 0.0;
                    })
                })
                .unwrap()
        })
        .collect();
    assert!(cfgs.iter().all(runs_on_lanes));
    let (runs, n) = counting(|| simulate_batch(&cfgs));
    assert!(runs.iter().all(|r| r.as_ref().is_ok_and(|r| r.metrics.completed)));
    n
}

/// The scalar engine on three presets, and a batch on the lanes with refills.
#[test]
fn metrics_only_rollouts_do_not_allocate_per_tick() {
    for preset in ["bench-pcc-1khz", "paper-exp-sine-pcc", "paper-sim-pcc-k5"] {
        let (short, long) = (allocations(preset, 0.5), allocations(preset, 5.0));
        assert_eq!(short, long, "{preset}: {short} allocations for 0.5 s, {long} for 5 s");
    }
    let (short, long) = (batch_allocations(0.5), batch_allocations(5.0));
    assert_eq!(short, long, "batch: {short} allocations for 0.5 s runs, {long} for 5 s runs");
}
