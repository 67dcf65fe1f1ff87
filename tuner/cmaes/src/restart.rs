//! Starting and restarting: the first (re)start from x0; IPOP when a (re)start ends on TolX,
//! TolFun, ConditionNumber, Stagnation, TolUpSigma or a numerical failure: λ doubles, σ = σ0,
//! and the mean is drawn uniformly in the box ([`RestartMean::Uniform`], the default; without
//! bounds, or with [`RestartMean::X0`], it restarts from x0). Budget and Target end the solver.

use rand::Rng;

use super::distribution::Distribution;
use super::lagrangian::AlState;
use super::settings::{RestartMean, Settings, default_population_size};
use super::stop::{KeyHistory, Stop};
use super::{CmaEs, Run};

impl Settings {
    /// λ of restart `restart` (0 = the first run): λ₀ 2^restart, with λ₀ = `population_size`
    /// or 4 + ⌊3 ln n⌋.
    pub(super) fn lambda_of_restart(&self, n: usize, restart: usize) -> usize {
        let initial = self.population_size.unwrap_or_else(|| default_population_size(n, 1));
        initial << restart
    }

    /// Evaluations of one generation: λ, plus the mean in AL mode.
    pub(super) fn evaluations_per_generation(&self, lambda: usize) -> u64 {
        lambda as u64 + u64::from(self.ranking == super::Ranking::AugmentedLagrangian)
    }
}

impl Run {
    fn new(mean: Vec<f64>, sigma: f64, lambda: usize) -> Self {
        Run { distribution: Distribution::new(mean, sigma, lambda), keys: KeyHistory::default() }
    }
}

impl CmaEs {
    /// Whether one more generation of λ candidates fits the budget.
    pub(super) fn budget_allows(&self, lambda: usize) -> bool {
        self.settings
            .max_evaluations
            .is_none_or(|b| self.evaluations.saturating_add(self.settings.evaluations_per_generation(lambda)) <= b)
    }

    /// Starts the first run if not started yet (idempotent, so safe after a resume).
    pub(super) fn ensure_started(&mut self) {
        if self.run.is_some() || self.stop.is_some() {
            return;
        }
        let lambda = self.settings.lambda_of_restart(self.dimension(), 0);
        if !self.budget_allows(lambda) {
            self.stop = Some(Stop::Budget);
            self.run_stops.push(Stop::Budget);
            return;
        }
        let mean = self.genotype_of(&self.x0);
        self.run = Some(Run::new(mean, self.settings.sigma0, lambda));
    }

    /// Ends the current run for `reason`: restart (IPOP) or stop.
    pub(super) fn end_run(&mut self, reason: Stop) {
        self.run_stops.push(reason);
        let restartable = !matches!(reason, Stop::Budget | Stop::Target | Stop::Converged | Stop::MaxRestarts);
        if !restartable {
            self.stop = Some(reason);
            return;
        }
        if self.restarts >= self.settings.ipop_restarts {
            self.stop = Some(if self.settings.ipop_restarts > 0 { Stop::MaxRestarts } else { reason });
            return;
        }
        let lambda = self.settings.lambda_of_restart(self.dimension(), self.restarts + 1);
        if !self.budget_allows(lambda) {
            self.stop = Some(Stop::Budget);
            return;
        }
        self.restarts += 1;
        let pheno = match (&self.bounds, self.settings.restart_mean) {
            (Some(b), RestartMean::Uniform) => {
                let rng = &mut self.rng;
                (0..self.x0.len())
                    .map(|i| {
                        let u: f64 = rng.random();
                        b.lower[i] + u * (b.upper[i] - b.lower[i])
                    })
                    .collect()
            }
            _ => self.x0.clone(),
        };
        let mean = self.genotype_of(&pheno);
        self.run = Some(Run::new(mean, self.settings.sigma0, lambda));
        self.al = AlState::default();
    }
}
