//! The serial chain's per-call dynamics allocate nothing: every workspace is a fixed-capacity
//! array on the stack. Counted with a wrapping global allocator (its own test binary, as in
//! `no_alloc.rs`), only on the thread that runs the calls, after the chain is built.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;
use std::sync::atomic::{AtomicUsize, Ordering};

use funnelbot_env::chain::{Chain, ChainConfig, JointVector, PRESET_NAMES};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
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

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counting<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTED.with(|c| c.set(true));
    let out = f();
    COUNTED.with(|c| c.set(false));
    (out, ALLOCATIONS.load(Ordering::Relaxed) - before)
}

/// 1,000 RK4 steps and every dynamics entry point, on each preset: zero allocations. The
/// counter itself is checked to count (a `Vec` made inside the window is seen).
#[test]
fn chain_dynamics_do_not_allocate() {
    let (_, seen) = counting(|| black_box(vec![1.0f64; 16]));
    assert!(seen >= 1, "the counter counts");
    for name in PRESET_NAMES {
        let chain = Chain::actual(&ChainConfig::preset(name).unwrap()).unwrap();
        let n = chain.n_joints();
        let mut q = JointVector::zeros();
        let mut dq = JointVector::zeros();
        for i in 0..n {
            q[i] = 0.3 + 0.1 * i as f64;
            dq[i] = 0.5 - 0.2 * i as f64;
        }
        let ((q, dq, sum), allocations) = counting(|| {
            let (mut q, mut dq) = (q, dq);
            let mut sum = 0.0;
            for _ in 0..1000 {
                let target = q;
                (q, dq) = chain.rk4_step(5e-4, &q, &dq, |q, dq| 20.0 * (target - q) - 2.0 * dq);
                sum += chain.mass_matrix(&q)[(0, 0)]
                    + chain.bias(&q, &dq)[0]
                    + chain.gravity(&q)[0]
                    + chain.coriolis_times_dq(&q, &dq)[0]
                    + chain.inverse_dynamics(&q, &dq, &dq)[0]
                    + chain.energy(&q, &dq);
            }
            (q, dq, sum)
        });
        assert!(sum.is_finite() && q.iter().chain(dq.iter()).all(|x| x.is_finite()), "{name}");
        assert_eq!(allocations, 0, "{name}: {allocations} allocations in 1,000 steps");
    }
}
