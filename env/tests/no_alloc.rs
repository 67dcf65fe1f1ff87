//! A metrics-only rollout allocates nothing per tick or step: a run ten times longer makes
//! exactly as many allocations (all of them set-up). Counted with the wrapping global allocator
//! of `counting/mod.rs`, only on the thread that runs the rollout.

use funnelbot_env::batch::runs_on_lanes;
use funnelbot_env::lanes::LANES;
use funnelbot_env::{Config, Resolved, simulate, simulate_batch};

#[path = "counting/mod.rs"]
mod counting;

use counting::counting;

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
