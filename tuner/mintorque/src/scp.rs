//! The SCP iteration: the continuation in the friction smoothing and one stage's
//! trust-region loop (ratio test, penalty increase, stop rules) as stated in the parent
//! module's docs.

use std::time::Instant;

use super::transcription::{Iterate, Step, Transcription};
use super::{Iteration, MinTorqueSettings, MinTorqueStatus};
use crate::MinTorqueError;

/// Friction smoothing ε (rad/s) of the first continuation stage: tanh(q̇/ε) is gentle enough
/// there that the linear model holds over large steps.
pub(super) const FIRST_SMOOTHING: f64 = 0.3;
/// ε shrinks by this factor from stage to stage until it reaches the plant's own.
pub(super) const SMOOTHING_STEP: f64 = 3.0;

/// The most continuation stages: a plant far stiffer than the Scorbot's (ε = 1e-12 would take
/// 24 stages of ×3) gets larger steps instead of more stages.
pub(super) const MAX_STAGES: usize = 6;

/// The continuation schedule: ε_plant · r^j down to ε_plant, starting at or above
/// [`FIRST_SMOOTHING`] (just ε_plant when it is already that smooth), with r =
/// [`SMOOTHING_STEP`] or, where that would take more than [`MAX_STAGES`] stages, the ratio that
/// takes that many.
pub(super) fn smoothing_schedule(eps: f64) -> Vec<f64> {
    let span = (FIRST_SMOOTHING / eps).max(1.0);
    let step = SMOOTHING_STEP.max(span.powf(1.0 / (MAX_STAGES - 1) as f64));
    let mut stages = vec![eps];
    while stages.len() < MAX_STAGES && *stages.last().unwrap() * step <= FIRST_SMOOTHING * 1.0001 {
        stages.push(stages.last().unwrap() * step);
    }
    stages.reverse();
    stages
}

/// The SCP state carried from stage to stage.
pub(super) struct Scp<'a> {
    pub(super) settings: &'a MinTorqueSettings,
    pub(super) mu: f64,
    /// The trust radius a stage ended with, the next one's start.
    pub(super) radius: Option<f64>,
    pub(super) iterations: Vec<Iteration>,
}

impl Scp<'_> {
    /// Iterate on one stage from the plan `guess` until `tol` or the remaining budget; returns
    /// the last exact iterate and how the stage ended.
    ///
    /// An intermediate stage (`last == false`) only prepares the next one: it stops at `tol`, at
    /// a stall or after `max_iterations / 8` iterations, whatever its violation.
    pub(super) fn stage<const J: usize, const X: usize, const Z: usize>(
        &mut self,
        problem: &Transcription<J, X, Z>,
        guess: &Iterate<J, X>,
        smoothing: f64,
        last: bool,
    ) -> Result<(Iterate<J, X>, MinTorqueStatus), MinTorqueError> {
        let tol = self.settings.tol;
        let budget = if last {
            self.settings.max_iterations
        } else {
            (self.iterations.len() + self.settings.max_iterations / 8).min(self.settings.max_iterations)
        };
        let settings = self.settings;
        let gains = problem.lqr_gains(&problem.linearise(guess))?;
        let mut it = problem
            .rollout(guess, &gains)
            .ok_or_else(|| MinTorqueError::Optimiser("the closed-loop rollout of the first plan diverged".into()))?;
        let mut rho = self.radius.unwrap_or(settings.trust_radius);
        let max_radius = 100.0 * settings.trust_radius;
        let (mut j, mut violation) = problem.merit(&it, self.mu);
        if !problem.cost(&it).is_finite() {
            // ∫‖τ‖² overflows: the plant's fault (a mass of 1e300 kg), not a lack of feasibility.
            return Err(MinTorqueError::invalid(
                "plant",
                "a plant whose torques overflow ∫‖τ‖²dt on the first plan",
                "masses, inertias, payload and friction of a physical arm",
            ));
        }
        let mut lin = problem.linearise(&it);
        let mut gains = problem.lqr_gains(&lin)?;
        while self.iterations.len() < budget {
            let mu = self.mu;
            let t0 = Instant::now();
            let Step { plan, model, qp_iterations, solved, by_clarabel } = problem.subproblem(&it, &lin, rho, mu)?;
            let qp_seconds = t0.elapsed().as_secs_f64();
            let trial = problem.rollout(&plan, &gains);
            let (jt, vt) = trial.as_ref().map_or((f64::INFINITY, f64::INFINITY), |t| problem.merit(t, mu));
            let predicted = j - model;
            let actual = j - jt;
            let ratio = if predicted > 0.0 { actual / predicted } else { f64::NAN };
            let accepted = predicted > 0.0 && ratio > settings.accept_ratio;
            let mut record = Iteration {
                smoothing,
                penalty: mu,
                trust_radius: rho,
                merit: j,
                trial_merit: jt,
                trial_cost: trial.as_ref().map_or(f64::INFINITY, |t| problem.cost(t)),
                trial_violation: vt,
                predicted,
                actual,
                ratio,
                accepted,
                qp_iterations,
                seconds: 0.0,
                qp_seconds,
            };
            // Not where the trust region alone held the step back while the model was good: the
            // reduction it predicts is small because the region is, not because the point is
            // stationary (a stiff plant whose first steps barely move its large cost).
            let bounded = ratio > 0.75 && problem.step_fraction(&it, &plan, rho) > 0.999;
            let converged = solved && predicted <= tol * j.abs() && !bounded;
            let radius = rho;
            rho = if !accepted || ratio < 0.25 {
                0.5 * rho
            } else if ratio > 0.75 {
                (2.0 * rho).min(max_radius)
            } else {
                rho
            };
            if let (true, Some(t)) = (accepted, trial) {
                it = t;
                (j, violation) = (jt, vt);
                lin = problem.linearise(&it);
                gains = problem.lqr_gains(&lin)?;
            }
            record.seconds = t0.elapsed().as_secs_f64();
            if settings.verbose {
                eprintln!(
                    "mintorque {:>3}: ε {:.3} μ {:.0e} ρ {:.2e} J {:.6} → {:.6} (viol {:.2e}) pred {:.2e} ratio {:>7.3} {} qp {}{} it {:.3} s",
                    self.iterations.len(),
                    smoothing,
                    mu,
                    radius,
                    record.merit,
                    jt,
                    vt,
                    predicted,
                    ratio,
                    if accepted { "acc" } else { "rej" },
                    qp_iterations,
                    if by_clarabel { " (clarabel)" } else { "" },
                    record.seconds
                );
            }
            self.iterations.push(record);
            let stalled = radius < settings.min_trust_radius;
            if converged || stalled {
                if violation <= settings.violation_tol || !last {
                    self.radius = Some((2.0 * rho).clamp(1e-3 * settings.trust_radius, settings.trust_radius));
                    return Ok((it, if converged { MinTorqueStatus::Converged } else { MinTorqueStatus::Stalled }));
                }
                if self.mu >= settings.max_penalty {
                    return Err(MinTorqueError::Infeasible(format!(
                        "the constraint violation stays at {violation:.3e} (fraction of the funnel or limit) with \
                         the largest penalty μ = {mu:e}: no trajectory keeps the error inside the funnel (margin {}) \
                         within the actuator limits (a local certificate from SCP, not a proof)",
                        settings.margin
                    )));
                }
                self.mu = (10.0 * self.mu).min(settings.max_penalty);
                rho = (4.0 * rho).min(settings.trust_radius);
                (j, violation) = problem.merit(&it, self.mu);
            }
        }
        if last && violation > settings.violation_tol {
            return Err(MinTorqueError::Optimiser(format!(
                "{} SCP iterations without removing the constraint violation ({violation:.3e} > {:e}); raise \
                 max_iterations",
                self.iterations.len(),
                settings.violation_tol
            )));
        }
        self.radius = Some((2.0 * rho).clamp(1e-3 * settings.trust_radius, settings.trust_radius));
        Ok((it, MinTorqueStatus::MaxIterations))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_continuation_starts_smooth_and_ends_at_the_plants_smoothing() {
        let s = smoothing_schedule(0.01);
        assert_eq!(s.len(), 4, "{s:?}");
        assert!((s[0] - 0.27).abs() < 1e-12 && (s[3] - 0.01).abs() < 1e-15, "{s:?}");
        assert!(s.windows(2).all(|w| (w[0] / w[1] - SMOOTHING_STEP).abs() < 1e-9), "{s:?}");
        assert_eq!(smoothing_schedule(0.5), vec![0.5], "an already smooth plant needs no continuation");
        // A far stiffer plant gets larger steps, not more stages (24 of ×3 for 1e-12).
        let stiff = smoothing_schedule(1e-12);
        assert_eq!(stiff.len(), MAX_STAGES, "{stiff:?}");
        assert!(
            stiff[0] >= FIRST_SMOOTHING * 0.999 && stiff[MAX_STAGES - 1].to_bits() == 1e-12_f64.to_bits(),
            "{stiff:?}"
        );
    }
}
