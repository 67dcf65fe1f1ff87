//! Trusting a deserialised solver: [`CmaEs::check_resumable`] compares it with a fresh solver of
//! the same problem and checks every invariant a generation relies on, so that a truncated or
//! edited checkpoint is refused with the field, the value and what was expected, instead of
//! panicking (dimension mismatch, index out of bounds) or silently changing the run.

use super::distribution::Distribution;
use super::stop::STAGNATION_MAX_GENERATIONS;
use super::{Candidate, CmaEs, CmaesError, Generation};

fn bad(field: impl Into<String>, value: impl std::fmt::Display, expected: impl Into<String>) -> CmaesError {
    CmaesError::InvalidState { field: field.into(), value: value.to_string(), expected: expected.into() }
}

/// `v` has length `len` and only finite entries.
fn finite_vec(field: &str, v: &[f64], len: usize) -> Result<(), CmaesError> {
    if v.len() != len {
        return Err(bad(field, format!("{} entries", v.len()), format!("{len} entries")));
    }
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(bad(format!("{field}[{i}]"), v[i], "a finite number")),
        None => Ok(()),
    }
}

/// Bitwise equality of two vectors, else the first differing entry.
fn same_vec(field: &str, found: &[f64], expected: &[f64], why: &str) -> Result<(), CmaesError> {
    if found.len() != expected.len() {
        return Err(bad(field, format!("{} entries", found.len()), format!("{} entries ({why})", expected.len())));
    }
    match found.iter().zip(expected).position(|(a, b)| a.to_bits() != b.to_bits()) {
        Some(i) => Err(bad(format!("{field}[{i}]"), found[i], format!("{} ({why})", expected[i]))),
        None => Ok(()),
    }
}

fn not_nan(field: &str, v: f64) -> Result<(), CmaesError> {
    if v.is_nan() { Err(bad(field, v, "a number (not NaN)")) } else { Ok(()) }
}

impl CmaEs {
    /// Checks that this (deserialised) solver can continue the run that `fresh` — a new solver
    /// built from the same problem and settings — would start: same settings, x0 and bounds,
    /// dimensions n and n², a finite distribution with σ > 0 and C symmetric, λ as IPOP allows
    /// after the restarts done, counters consistent with the history and the budget, incumbents
    /// inside the box.
    pub fn check_resumable(&self, fresh: &CmaEs) -> Result<(), CmaesError> {
        self.check_set_up(fresh)?;
        let n = self.dimension();
        if self.restarts > self.settings.ipop_restarts {
            return Err(bad(
                "restarts",
                self.restarts,
                format!("<= settings.ipop_restarts = {}", self.settings.ipop_restarts),
            ));
        }
        if let Some(run) = &self.run {
            let lambda = self.settings.lambda_of_restart(n, self.restarts);
            self.check_distribution(&run.distribution, lambda)?;
            let kept = (run.distribution.generation as usize).min(STAGNATION_MAX_GENERATIONS);
            for (name, keys) in
                [("best", &run.keys.best), ("deb_best", &run.keys.deb_best), ("deb_median", &run.keys.deb_median)]
            {
                if keys.len() != kept {
                    return Err(bad(
                        format!("run.keys.{name}"),
                        format!("{} entries", keys.len()),
                        format!(
                            "{kept} entries (one per generation of this restart, at most {STAGNATION_MAX_GENERATIONS})"
                        ),
                    ));
                }
                if let Some(i) = keys.iter().position(|k| k.class > 1 || k.value.is_nan()) {
                    return Err(bad(
                        format!("run.keys.{name}[{i}]"),
                        format!("{:?}", keys[i]),
                        "class 0 or 1 and a value that is not NaN",
                    ));
                }
            }
            if run.distribution.generation > self.generation {
                return Err(bad(
                    "run.distribution.generation",
                    run.distribution.generation,
                    format!("<= generation = {}", self.generation),
                ));
            }
        }
        if self.run.is_none() && self.generation > 0 {
            return Err(bad(
                "run",
                "none",
                format!("the distribution of the restart after {} generations", self.generation),
            ));
        }
        self.check_al()?;
        self.check_counters()?;
        self.check_incumbents_recorded()?;
        for (name, c) in [("best_feasible", &self.best_feasible), ("least_violating", &self.least_violating)] {
            if let Some(c) = c {
                self.check_candidate(name, c)?;
            }
        }
        if let Some(c) = &self.best_feasible
            && !(c.fitness.violation <= 0.0)
        {
            return Err(bad("best_feasible.fitness.violation", c.fitness.violation, "0 (a feasible point)"));
        }
        Ok(())
    }

    /// Settings, x0 and bounds: valid and equal to those of `fresh`.
    fn check_set_up(&self, fresh: &CmaEs) -> Result<(), CmaesError> {
        self.settings.validate()?;
        if self.settings != fresh.settings {
            let found = serde_json::to_value(&self.settings).unwrap_or_default();
            let expected = serde_json::to_value(&fresh.settings).unwrap_or_default();
            let key = match (&found, &expected) {
                (serde_json::Value::Object(a), serde_json::Value::Object(b)) => {
                    a.keys().find(|k| a.get(*k) != b.get(*k)).cloned().unwrap_or_default()
                }
                _ => String::new(),
            };
            return Err(bad(
                format!("settings.{key}"),
                &found[&key],
                format!("{} (what the saved config gives)", expected[&key]),
            ));
        }
        let n = fresh.dimension();
        same_vec("x0", &self.x0, &fresh.x0, "one entry per searched parameter, the start the config gives")?;
        match (&self.bounds, &fresh.bounds) {
            (None, None) => {}
            (Some(b), Some(f)) => {
                finite_vec("bounds.lower", &b.lower, n)?;
                finite_vec("bounds.upper", &b.upper, n)?;
                if let Some(i) = (0..n).find(|&i| !(b.lower[i] < b.upper[i])) {
                    return Err(bad(
                        format!("bounds.lower[{i}]"),
                        b.lower[i],
                        format!("< bounds.upper[{i}] = {}", b.upper[i]),
                    ));
                }
                same_vec("bounds.lower", &b.lower, &f.lower, "the box the config gives")?;
                same_vec("bounds.upper", &b.upper, &f.upper, "the box the config gives")?;
            }
            (found, _) => {
                return Err(bad(
                    "bounds",
                    if found.is_some() { "a box" } else { "none" },
                    if fresh.bounds.is_some() { "a box" } else { "none" },
                ));
            }
        }
        Ok(())
    }

    fn check_distribution(&self, d: &Distribution, lambda: usize) -> Result<(), CmaesError> {
        let n = self.dimension();
        if d.lambda != lambda {
            return Err(bad(
                "run.distribution.lambda",
                d.lambda,
                format!("{lambda} (the initial population doubled at each of the {} restarts done)", self.restarts),
            ));
        }
        if !(d.sigma.is_finite() && d.sigma > 0.0) {
            return Err(bad("run.distribution.sigma", d.sigma, "finite and > 0"));
        }
        finite_vec("run.distribution.mean", &d.mean, n)?;
        finite_vec("run.distribution.ps", &d.ps, n)?;
        finite_vec("run.distribution.pc", &d.pc, n)?;
        finite_vec("run.distribution.c", &d.c, n * n)?;
        finite_vec("run.distribution.b", &d.b, n * n)?;
        finite_vec("run.distribution.d", &d.d, n)?;
        if let Some(i) = d.d.iter().position(|&x| !(x > 0.0)) {
            return Err(bad(format!("run.distribution.d[{i}]"), d.d[i], "> 0 (√eigenvalues of a positive definite C)"));
        }
        for i in 0..n {
            for j in 0..i {
                let (a, b) = (d.c[i * n + j], d.c[j * n + i]);
                if (a - b).abs() > 1e-12 * a.abs().max(b.abs()) {
                    return Err(bad(
                        format!("run.distribution.c[{i}, {j}]"),
                        a,
                        format!("c[{j}, {i}] = {b} (C is symmetric)"),
                    ));
                }
            }
        }
        Ok(())
    }

    fn check_al(&self) -> Result<(), CmaesError> {
        for (name, v) in [("al.lam", self.al.lam), ("al.mu", self.al.mu)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(name, v, "finite and >= 0"));
            }
        }
        if let Some((f, g)) = self.al.prev
            && !(f.is_finite() && g.is_finite())
        {
            return Err(bad("al.prev", format!("({f}, {g})"), "finite (f, g) at the previous mean"));
        }
        Ok(())
    }

    /// Evaluations and generations against the history and the budget.
    fn check_counters(&self) -> Result<(), CmaesError> {
        if let Some(b) = self.settings.max_evaluations
            && self.evaluations > b
        {
            return Err(bad(
                "evaluations",
                self.evaluations,
                format!("<= settings.max_evaluations = {b} (the budget)"),
            ));
        }
        if self.history.len() as u64 != self.generation {
            return Err(bad(
                "history",
                format!("{} records", self.history.len()),
                format!("{} records (one per generation)", self.generation),
            ));
        }
        let mut evaluations = 0u64;
        for (i, g) in self.history.iter().enumerate() {
            self.check_record(i, g)?;
            evaluations = evaluations.saturating_add(self.settings.evaluations_per_generation(g.population_size));
            if g.evaluations != evaluations {
                return Err(bad(
                    format!("history[{i}].evaluations"),
                    g.evaluations,
                    format!("{evaluations} (the evaluations of the generations before it)"),
                ));
            }
        }
        if evaluations != self.evaluations {
            return Err(bad("evaluations", self.evaluations, format!("{evaluations} (the sum over the history)")));
        }
        Ok(())
    }

    /// The incumbents are those the last record reports.
    fn check_incumbents_recorded(&self) -> Result<(), CmaesError> {
        let last = self.history.last();
        let recorded = last.and_then(|g| g.best_feasible_objective);
        let kept = self.best_feasible.as_ref().map(|c| c.fitness.objective);
        if recorded.map(f64::to_bits) != kept.map(f64::to_bits) {
            return Err(bad(
                "best_feasible",
                kept.map_or("none".into(), |f| format!("a point of objective {f}")),
                recorded.map_or("none (no feasible point recorded)".into(), |f| {
                    format!("a point of objective {f} (the last record)")
                }),
            ));
        }
        if last.is_some() != self.least_violating.is_some() {
            return Err(bad(
                "least_violating",
                if self.least_violating.is_some() { "a point" } else { "none" },
                if last.is_some() { "a point (generations were run)" } else { "none (no generation was run)" },
            ));
        }
        if let (Some(g), Some(c)) = (last, &self.least_violating)
            && g.least_violation.to_bits() != c.fitness.violation.to_bits()
        {
            return Err(bad(
                "least_violating.fitness.violation",
                c.fitness.violation,
                format!("{} (the last record)", g.least_violation),
            ));
        }
        Ok(())
    }

    fn check_record(&self, i: usize, g: &Generation) -> Result<(), CmaesError> {
        let field = |name: &str| format!("history[{i}].{name}");
        if g.generation != i as u64 {
            return Err(bad(field("generation"), g.generation, i.to_string()));
        }
        if g.restart > self.restarts {
            return Err(bad(field("restart"), g.restart, format!("<= restarts = {}", self.restarts)));
        }
        let lambda = self.settings.lambda_of_restart(self.dimension(), g.restart);
        if g.population_size != lambda {
            return Err(bad(
                field("population_size"),
                g.population_size,
                format!("{lambda} (λ of restart {})", g.restart),
            ));
        }
        if !(g.sigma.is_finite() && g.sigma > 0.0) {
            return Err(bad(field("sigma"), g.sigma, "finite and > 0"));
        }
        if !(0.0..=1.0).contains(&g.feasible_fraction) {
            return Err(bad(field("feasible_fraction"), g.feasible_fraction, "in [0, 1]"));
        }
        for (name, v) in [
            ("generation_min_violation", g.generation_min_violation),
            ("least_violation", g.least_violation),
            ("condition_number", g.condition_number),
            ("best_feasible_objective", g.best_feasible_objective.unwrap_or(0.0)),
            ("generation_best_objective", g.generation_best_objective.unwrap_or(0.0)),
            ("al_multiplier", g.al_multiplier.unwrap_or(0.0)),
            ("al_penalty", g.al_penalty.unwrap_or(0.0)),
        ] {
            not_nan(&field(name), v)?;
        }
        Ok(())
    }

    fn check_candidate(&self, name: &str, c: &Candidate) -> Result<(), CmaesError> {
        let n = self.dimension();
        finite_vec(&format!("{name}.x"), &c.x, n)?;
        if let Some(b) = &self.bounds
            && let Some(i) = (0..n).find(|&i| !b.contains(i, c.x[i]))
        {
            return Err(bad(
                format!("{name}.x[{i}]"),
                c.x[i],
                format!("in [{}, {}] (the box)", b.lower[i], b.upper[i]),
            ));
        }
        let f = &c.fitness;
        for (field, v) in [("objective", f.objective), ("violation", f.violation), ("constraint", f.constraint)] {
            not_nan(&format!("{name}.fitness.{field}"), v)?;
        }
        if !(f.violation >= 0.0) {
            return Err(bad(format!("{name}.fitness.violation"), f.violation, ">= 0"));
        }
        Ok(())
    }
}
