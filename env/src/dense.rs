//! The dense-time margin: a lower bound of the spec margin over each whole control interval,
//! not only at its ticks (docs/model.md, "Dense-time margin", has the proof).
//!
//! Per joint and side σ (+1 the upper bound F_p, −1 the lower F_n), D_σ = F_σ − σe is the
//! distance to that side's wall; the spec margin is min_σ D_σ/F_σ. Inside a control interval the
//! plant's input is held, so the error is smooth there. The interval's RK4 substeps give nodes
//! (e, ė and the funnel's F, Ḟ at every substep's end; the ticks are the first and last), and
//! over each substep [t_a, t_a + h] the margin is bounded from its two nodes:
//!
//! 1. the cubic Hermite interpolant p of D_σ through D_σ and Ḋ_σ at both nodes, and its exact
//!    minimum on the substep (a quadratic's roots);
//! 2. minus the Hermite remainder h⁴·M4/384 with M4 ≥ sup|e⁗|: the reference's fourth
//!    derivative (exact for sines and point-to-point moves) plus κ times the plant's, estimated
//!    from the substep's RK4 stages (a second difference of q̈, [`stage_mismatch`]); F's own
//!    remainder has the safe sign (F⁗ ≥ 0), so F shares the interpolant;
//! 3. divided by F_σ at the node where that is the smaller bound (F decreases).
//!
//! Each substep's bound is also min-ed with both nodes' own margins, so the interval's (the least
//! of its substeps') is never above the ticks' sampled margins, bit for bit. Both engines and the
//! arm loop feed [`Pending`] the same inputs per lane, in the same order, so the dense margin
//! keeps the lanes' bits equal to the scalar loop's.

/// The safety factor κ on the plant's estimated fourth derivative. The estimate (a second
/// difference of the RK4 stages) is not a bound of sup|q⁗|: κ is calibrated on random substeps of
/// the arm against a 1024× finer integration
/// (`dense::tests::never_above_the_true_margin_of_the_simulated_arm`), where κ = 0 fails and
/// κ = 1 holds; 8 is the margin over that. docs/model.md states what is proved and what is
/// measured.
pub(crate) const KAPPA: f64 = 8.0;

/// A few ulps of the quantities the interpolant is formed from: the floating-point guard.
const ROUNDING: f64 = 1.0 / 281_474_976_710_656.0; // 2⁻⁴⁸

/// One joint at one tick: what the bound needs of it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Node {
    /// e = q − q_d (rad).
    pub e: f64,
    /// ė = q̇ − q̇_d (rad/s).
    pub de: f64,
    /// (F_p, Ḟ_p) of the spec funnel.
    pub upper: (f64, f64),
    /// (F_n, Ḟ_n) of the spec funnel.
    pub lower: (f64, f64),
}

impl Node {
    /// The sampled margin 1 − |e|/F_active, with the bits of the metrics' own.
    #[inline(always)]
    fn margin(&self) -> f64 {
        let bound = if self.e >= 0.0 { self.upper.0 } else { self.lower.0 };
        1.0 - self.e.abs() / bound
    }
}

/// The dense margin of one joint over one interval and, for a breach record, where it is lowest
/// (the end of that substep) and the error and bound that give it: 1 − |error|/bound = margin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct IntervalMargin {
    pub margin: f64,
    pub t: f64,
    pub error: f64,
    pub bound: f64,
}

/// |a1 − a2 − a3 + a4|, the RK4 stages' second difference of q̈ over a substep of length h:
/// 4|Δ|/h² estimates |q⁗| there (for a quartic q, Δ = q⁗h²/4 to leading order).
#[inline(always)]
pub(crate) fn stage_mismatch(a: [f64; 4]) -> f64 {
    (a[0] - a[1] - a[2] + a[3]).abs()
}

/// One joint's control interval in progress: the node its current RK4 substep started at, that
/// substep's stage mismatch, and the lowest margin of the interval's substeps closed so far.
/// Fixed size; the sims keep one per joint.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Pending {
    start: Option<Node>,
    mismatch: f64,
    low: Option<IntervalMargin>,
}

impl Pending {
    /// The RK4 stages (q̈ of this joint) of the substep in progress.
    #[inline(always)]
    pub(crate) fn stages(&mut self, a: [f64; 4]) {
        self.mismatch = stage_mismatch(a);
    }

    /// The node `end` at `t_end` ends the substep in progress (of length `h`) and starts the
    /// next; `reference_slack` is the reference's remainder over it ([`ReferenceBound::slack`]).
    /// `floor`: a margin at or above which nothing the run reports changes (the larger of the
    /// run's least margin so far and the violation's threshold margin); a substep whose quick
    /// bound ([`quick_margin`]) is above it keeps that bound instead of the exact one: the same
    /// metrics, for a fraction of the work.
    #[inline(always)]
    pub(crate) fn substep(&mut self, end: Node, t_end: f64, h: f64, reference_slack: f64, floor: f64) {
        let Some(start) = self.start.replace(end) else { return };
        // κ·(4|Δ|/h²)·h⁴/384: the plant's fourth derivative estimated from the stages.
        let slack = KAPPA * h * h * std::mem::take(&mut self.mismatch) / 96.0 + reference_slack;
        let quick = quick_margin(&start, &end, h, slack);
        let m = if quick > floor {
            Some(IntervalMargin { margin: quick, t: t_end, error: 0.0, bound: 1.0 })
        } else {
            interval_margin(&start, &end, h, slack).map(|m| IntervalMargin { t: t_end, ..m })
        };
        if let Some(m) = m
            && self.low.is_none_or(|low| m.margin < low.margin)
        {
            self.low = Some(m);
        }
    }

    /// The tick `end` at `t` ends the last substep and the control interval: the interval's dense
    /// margin, the least of its substeps' (`None` for the first tick, or when an input was not
    /// finite). `floor` as for [`Pending::substep`].
    #[inline(always)]
    pub(crate) fn close(
        &mut self,
        end: Node,
        t: f64,
        h: f64,
        reference_slack: f64,
        floor: f64,
    ) -> Option<IntervalMargin> {
        self.substep(end, t, h, reference_slack, floor);
        self.low.take()
    }
}

/// A cheaper, looser lower bound than [`interval_margin`] over the same substep: the minimum of
/// the interpolant's Bernstein coefficients (D_a, D_a + hḊ_a/3, D_b − hḊ_b/3, D_b: the
/// interpolant lies in their convex hull) in place of its exact minimum. NaN when an input is.
#[inline(always)]
pub(crate) fn quick_margin(a: &Node, b: &Node, h: f64, slack: f64) -> f64 {
    let guard = ROUNDING * (a.upper.0.max(a.lower.0) + a.e.abs() + b.e.abs());
    let side = |sigma: f64, fa: (f64, f64), fb: (f64, f64)| {
        let (d0, d1) = (fa.0 - sigma * a.e, fb.0 - sigma * b.e);
        let c1 = d0 + h * (fa.1 - sigma * a.de) / 3.0;
        let c2 = d1 - h * (fb.1 - sigma * b.de) / 3.0;
        let l = d0.min(c1).min(c2).min(d1) - slack - guard;
        if l >= 0.0 { l / fa.0 } else { l / fb.0 }
    };
    side(1.0, a.upper, b.upper).min(side(-1.0, a.lower, b.lower))
}

/// What the bound needs of a joint's reference q_d: sup|q_d⁗| and the instants where q_d⃛ jumps,
/// with the largest jump.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct ReferenceBound {
    /// ≥ sup|q_d⁗| (rad/s⁴), away from the kinks.
    pub fourth: f64,
    /// |jump of q_d⃛| at a kink (rad/s³).
    pub jump: f64,
    /// Where q_d⃛ jumps by `jump` (a point-to-point move's start and end; unused when `jump` = 0).
    pub kinks: [f64; 2],
}

impl ReferenceBound {
    /// A sine A sin(ωt + φ) + c: |A|ω⁴ exactly.
    pub(crate) fn sine(amplitude: f64, omega: f64) -> Self {
        Self { fourth: amplitude.abs() * omega.powi(4), ..Self::default() }
    }

    /// The quintic rest-to-rest move by `delta` in `move_time` from `t_start`:
    /// s⁗ = (720τ − 360)/T⁴ inside, and s⃛ jumps by 60/T³ at both ends.
    pub(crate) fn quintic(delta: f64, t_start: f64, move_time: f64) -> Self {
        let d = delta.abs();
        Self {
            fourth: 360.0 * d / move_time.powi(4),
            jump: 60.0 * d / move_time.powi(3),
            kinks: [t_start, t_start + move_time],
        }
    }

    /// An estimate for a reference with no closed form (the task-space circle, an arm's task
    /// path): twice the largest fourth difference of q_d sampled every `step` s. Not rigorous;
    /// the term it feeds is below 1e-12 rad at the presets' rates.
    pub(crate) fn estimated(samples: impl Iterator<Item = f64>, step: f64) -> Self {
        let mut w = [f64::NAN; 5];
        let mut largest = 0.0_f64;
        for (k, x) in samples.enumerate() {
            w.rotate_left(1);
            w[4] = x;
            if k >= 4 {
                let d4 = w[0] - 4.0 * w[1] + 6.0 * w[2] - 4.0 * w[3] + w[4];
                largest = largest.max(d4.abs());
            }
        }
        Self { fourth: 2.0 * largest / step.powi(4), ..Self::default() }
    }

    /// The remainder the reference adds over [t_a, t_a + T] (rad): T⁴ sup|q_d⁗|/384, plus
    /// T³|jump|/192 when a kink lies in the interval (the largest Hermite error of a unit jump of
    /// the third derivative).
    #[inline(always)]
    pub(crate) fn slack(&self, t_a: f64, period: f64) -> f64 {
        let t3 = period * period * period;
        let smooth = t3 * period * self.fourth / 384.0;
        let kink = self.jump > 0.0 && self.kinks.iter().any(|&c| c >= t_a && c <= t_a + period);
        if kink { smooth + t3 * self.jump / 192.0 } else { smooth }
    }
}

/// The dense margin over [t_a, t_a + T] from the nodes at its ends (`t` left 0), with
/// `slack` ≥ sup|e − p_e| (rad), the remainder of the Hermite interpolant of e; `None` if an input
/// is not finite.
#[inline(always)]
pub(crate) fn interval_margin(a: &Node, b: &Node, period: f64, slack: f64) -> Option<IntervalMargin> {
    let inputs = [a.e, a.de, b.e, b.de, a.upper.0, a.upper.1, a.lower.0, a.lower.1, b.upper.0, b.upper.1];
    if !inputs.iter().chain(&[b.lower.0, b.lower.1, slack]).all(|x| x.is_finite()) {
        return None;
    }
    let guard = ROUNDING * (a.upper.0.max(a.lower.0) + a.e.abs() + b.e.abs());
    let mut best = IntervalMargin { margin: f64::INFINITY, t: 0.0, error: 0.0, bound: 1.0 };
    for (sigma, fa, fb) in [(1.0, a.upper, b.upper), (-1.0, a.lower, b.lower)] {
        let d0 = fa.0 - sigma * a.e;
        let d1 = fb.0 - sigma * b.e;
        let s0 = period * (fa.1 - sigma * a.de);
        let s1 = period * (fb.1 - sigma * b.de);
        let low = cubic_hermite_min(d0, s0, d1, s1) - slack - guard;
        let margin = if low >= 0.0 { low / fa.0 } else { low / fb.0 };
        if margin < best.margin {
            // The breach record's error and bound: 1 − |error|/bound = margin (for low ≤ 0).
            best = IntervalMargin { margin, t: 0.0, error: sigma * (fb.0 - low), bound: fb.0 };
        }
    }
    best.margin = best.margin.min(a.margin()).min(b.margin());
    Some(best)
}

/// min over θ ∈ [0, 1] of the cubic with p(0) = d0, p'(0) = s0, p(1) = d1, p'(1) = s1.
#[inline(always)]
pub(crate) fn cubic_hermite_min(d0: f64, s0: f64, d1: f64, s1: f64) -> f64 {
    // p(θ) = d0 + s0 θ + c2 θ² + c3 θ³.
    let c2 = 3.0 * (d1 - d0) - 2.0 * s0 - s1;
    let c3 = 2.0 * (d0 - d1) + s0 + s1;
    let p = |x: f64| d0 + x * (s0 + x * (c2 + x * c3));
    let mut low = d0.min(d1);
    // p'(θ) = 3c3 θ² + 2c2 θ + s0: its roots by the cancellation-free formula.
    let (qa, qb, qc) = (3.0 * c3, 2.0 * c2, s0);
    let disc = qb * qb - 4.0 * qa * qc;
    if disc >= 0.0 {
        let q = -0.5 * (qb + disc.sqrt().copysign(qb));
        for root in [q / qa, qc / q] {
            if root > 0.0 && root < 1.0 {
                low = low.min(p(root));
            }
        }
    }
    low
}

#[cfg(test)]
mod tests;
