//! Which corners of the box to visit.
//!
//! With at most `corner_limit` corner dimensions and 2^d within the corner budget, every corner
//! once ([`all_corners`], binary counting order). Otherwise a strength-3 two-level orthogonal
//! array ([`covering_design`]), filled up to the budget with distinct random corners.
//!
//! # The covering design
//! The Sylvester–Hadamard array of order N = 2^k > d (row i, column j ∈ 1..=d: the parity of
//! popcount(i & j)) is an orthogonal array of strength 2: distinct non-zero column labels are
//! linearly independent over GF(2). Its foldover (every row and its complement) has strength 3:
//! three columns with independent labels already show all 8 sign patterns; three with
//! j₃ = j₁ ⊕ j₂ show the 4 even-parity ones, and the complements add the 4 odd-parity ones. So
//! 2N ≤ 4d runs test every interaction of three perturbations at their extremes (e.g. payload,
//! friction and disturbance high together), the mechanism the worst cases found so far need.
//! It is the classical resolution-IV foldover design; a crate for it would be larger than these
//! few lines (none of the covering-array crates is kept up).

use std::collections::HashSet;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Every corner of {0, 1}^d exactly once: corner k has bit j = (k >> j) & 1 (d ≤ 63).
pub fn all_corners(d: usize) -> impl Iterator<Item = Vec<bool>> {
    assert!(d < 64, "2^{d} corners cannot be enumerated");
    (0..1u64 << d).map(move |k| (0..d).map(|j| (k >> j) & 1 == 1).collect())
}

/// The foldover of the Sylvester–Hadamard array restricted to d columns (module docs): 2N rows,
/// N the smallest power of two > d; empty for d = 0.
pub fn covering_design(d: usize) -> Vec<Vec<bool>> {
    if d == 0 {
        return Vec::new();
    }
    let n = (d + 1).next_power_of_two();
    let half: Vec<Vec<bool>> = (0..n).map(|i| (1..=d).map(|j| (i & j).count_ones() % 2 == 1).collect()).collect();
    let folded: Vec<Vec<bool>> = half.iter().map(|row| row.iter().map(|b| !b).collect()).collect();
    half.into_iter().chain(folded).collect()
}

/// The corners to visit for the corner dimensions `dims` (indices into the box's dimensions)
/// within `budget` evaluations; each corner as one bit per entry of `dims`, none twice.
pub(super) fn plan(dims: &[usize], budget: u64, corner_limit: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<bool>> {
    let d = dims.len();
    let budget = usize::try_from(budget).unwrap_or(usize::MAX);
    if d == 0 || budget == 0 {
        return Vec::new();
    }
    if d <= corner_limit && (1usize << d) <= budget {
        return all_corners(d).collect();
    }
    let mut seen = HashSet::new();
    let mut out: Vec<Vec<bool>> = covering_design(d).into_iter().filter(|c| seen.insert(c.clone())).collect();
    out.truncate(budget);
    // Distinct random corners until the budget (or every corner) is used; the attempt limit
    // only matters when almost every corner has been drawn.
    let total = if d < 63 { 1u64 << d } else { u64::MAX };
    let target = (budget as u64).min(total) as usize;
    let mut attempts = 0usize;
    while out.len() < target && attempts < 64 * target {
        attempts += 1;
        let c: Vec<bool> = (0..d).map(|_| rng.random_bool(0.5)).collect();
        if seen.insert(c.clone()) {
            out.push(c);
        }
    }
    out
}
