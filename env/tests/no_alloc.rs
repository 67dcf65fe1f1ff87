//! A metrics-only rollout allocates nothing per tick or step: a run ten times longer makes
//! exactly as many allocations (all of them set-up). Counted with a wrapping global allocator,
//! the one place this workspace allows `unsafe`.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use funnelbot_env::batch::{LANES, runs_on_lanes};
use funnelbot_env::{Config, Resolved, simulate, simulate_batch};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards every call unchanged to the system allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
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
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let m = simulate(&cfg).unwrap().metrics;
    assert!(m.completed && m.breach.is_none(), "{preset}: {m:?}");
    ALLOCATIONS.load(Ordering::Relaxed) - before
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
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let runs = simulate_batch(&cfgs);
    let n = ALLOCATIONS.load(Ordering::Relaxed) - before;
    assert!(runs.iter().all(|r| r.as_ref().is_ok_and(|r| r.metrics.completed)));
    n
}

/// One test (not several) so no other thread allocates while counting.
#[test]
fn metrics_only_rollouts_do_not_allocate_per_tick() {
    for preset in ["bench-pcc-1khz", "paper-exp-sine-pcc", "paper-sim-pcc-k5"] {
        let (short, long) = (allocations(preset, 0.5), allocations(preset, 5.0));
        assert_eq!(short, long, "{preset}: {short} allocations for 0.5 s, {long} for 5 s");
    }
    let (short, long) = (batch_allocations(0.5), batch_allocations(5.0));
    assert_eq!(short, long, "batch: {short} allocations for 0.5 s runs, {long} for 5 s runs");
}
