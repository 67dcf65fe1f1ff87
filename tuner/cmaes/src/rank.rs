//! Ranking a generation. Deb's feasibility rules (no parameters): a feasible candidate beats an
//! infeasible one; feasible candidates compare by objective, infeasible ones by violation, then
//! by objective. In AL mode the key is h = f + P(g) (see [`super::lagrangian`]) and Deb's rules
//! only break ties. Remaining ties go to the lower sample index, so the order is total and the
//! run deterministic.

use std::cmp::Ordering;

use serde::{Deserialize, Serialize};

use super::fitness::Fitness;
use super::real;

/// Deb's feasibility rules as a total order (smaller is better).
pub(super) fn deb_cmp(a: &Fitness, b: &Fitness) -> Ordering {
    match (a.violation <= 0.0, b.violation <= 0.0) {
        (true, false) => Ordering::Less,
        (false, true) => Ordering::Greater,
        (true, true) => a.objective.total_cmp(&b.objective),
        (false, false) => a.violation.total_cmp(&b.violation).then(a.objective.total_cmp(&b.objective)),
    }
}

/// Ranking key comparable across generations: class 0 (feasible / AL value) before class 1
/// (infeasible, by violation).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct Key {
    pub(super) class: u8,
    #[serde(with = "real")]
    pub(super) value: f64,
}

impl Key {
    /// Deb's key: the objective of a feasible candidate, the violation of an infeasible one.
    pub(super) fn deb(f: &Fitness) -> Key {
        if f.violation <= 0.0 { Key { class: 0, value: f.objective } } else { Key { class: 1, value: f.violation } }
    }

    pub(super) fn cmp(&self, other: &Key) -> Ordering {
        self.class.cmp(&other.class).then(self.value.total_cmp(&other.value))
    }

    /// Bitwise equality (a tie, for the flat-fitness rule and TolFun).
    pub(super) fn same(&self, other: &Key) -> bool {
        self.class == other.class && self.value.to_bits() == other.value.to_bits()
    }
}

/// A ranked generation: the ranking keys, the sample indices best first by those keys, and best
/// first by Deb's rules alone (what the stagnation rule and the telemetry read in either mode).
pub(super) struct Ranked {
    pub(super) keys: Vec<Key>,
    pub(super) order: Vec<usize>,
    pub(super) deb_order: Vec<usize>,
}

impl Ranked {
    /// Sorts the population `pop` by `keys`, ties by Deb's rules, then by index.
    pub(super) fn new(pop: &[Fitness], keys: Vec<Key>) -> Self {
        let lambda = pop.len();
        let mut order: Vec<usize> = (0..lambda).collect();
        order.sort_by(|&i, &j| keys[i].cmp(&keys[j]).then_with(|| deb_cmp(&pop[i], &pop[j])).then(i.cmp(&j)));
        let mut deb_order: Vec<usize> = (0..lambda).collect();
        deb_order.sort_by(|&i, &j| deb_cmp(&pop[i], &pop[j]).then(i.cmp(&j)));
        Ranked { keys, order, deb_order }
    }

    /// The best key of the generation.
    pub(super) fn best(&self) -> Key {
        self.keys[self.order[0]]
    }

    /// Flat fitness: the best and the ⌈0.1 + λ/4⌉-th candidates tie.
    pub(super) fn is_flat(&self) -> bool {
        let lambda = self.order.len();
        let flat_idx = ((0.1 + lambda as f64 / 4.0).ceil() as usize).min(lambda - 1);
        self.keys[self.order[0]].same(&self.keys[self.order[flat_idx]])
    }
}
