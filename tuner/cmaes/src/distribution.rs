//! The search distribution N(m, σ² C) of one (re)start: how it is sampled and updated.
//!
//! Sample: zₖ ~ N(0, I), yₖ = B D zₖ (C = B D² Bᵀ), xₖ = m + σ yₖ.
//!
//! Update from the steps y₁:λ, …, y_μ:λ of the μ best (weights of [`Strategy`]), ȳ = Σ wᵢ yᵢ:λ:
//!
//! * m ← m + σ ȳ;
//! * p_σ ← (1−c_σ) p_σ + √(c_σ(2−c_σ)μ_eff) C^{−1/2} ȳ;
//! * h_σ = [‖p_σ‖/√(1−(1−c_σ)^{2(g+1)}) < (1.4 + 2/(n+1)) E‖N‖] stalls p_c while σ is growing fast;
//! * p_c ← (1−c_c) p_c + h_σ √(c_c(2−c_c)μ_eff) ȳ;
//! * C ← (1−c₁−c_μ) C + c₁ (p_c p_cᵀ + (1−h_σ) c_c(2−c_c) C) + c_μ Σ wᵢ yᵢ:λ yᵢ:λᵀ, symmetrised;
//! * σ ← σ exp(min(1, (c_σ/d_σ)(‖p_σ‖/E‖N‖ − 1))), and σ ← σ exp(0.2 + c_σ/d_σ) on flat
//!   fitness (the best and the ⌈0.1 + λ/4⌉-th ranked candidates tie), as pycma does.
//!
//! C is decomposed (`nalgebra::SymmetricEigen`) after every update; when that fails or C is not
//! positive definite, B and D keep their previous values and the condition number is +∞ (the
//! ConditionNumber stop rule then ends the run).

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::real;
use super::strategy::Strategy;

/// Mean, step size, evolution paths and covariance of one (re)start. Matrices are stored
/// column-major n × n.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct Distribution {
    /// λ of this (re)start.
    pub(super) lambda: usize,
    /// Generations of this (re)start so far (g in h_σ).
    pub(super) generation: u64,
    #[serde(with = "real::vec")]
    pub(super) mean: Vec<f64>,
    #[serde(with = "real")]
    pub(super) sigma: f64,
    #[serde(with = "real::vec")]
    pub(super) ps: Vec<f64>,
    #[serde(with = "real::vec")]
    pub(super) pc: Vec<f64>,
    /// C.
    #[serde(with = "real::vec")]
    pub(super) c: Vec<f64>,
    /// Eigenvectors of C.
    #[serde(with = "real::vec")]
    pub(super) b: Vec<f64>,
    /// √eigenvalues of C.
    #[serde(with = "real::vec")]
    pub(super) d: Vec<f64>,
}

impl Distribution {
    /// N(mean, σ² I).
    pub(super) fn new(mean: Vec<f64>, sigma: f64, lambda: usize) -> Self {
        let n = mean.len();
        let eye: Vec<f64> = DMatrix::<f64>::identity(n, n).as_slice().to_vec();
        Distribution {
            lambda,
            generation: 0,
            mean,
            sigma,
            ps: vec![0.0; n],
            pc: vec![0.0; n],
            c: eye.clone(),
            b: eye,
            d: vec![1.0; n],
        }
    }

    pub(super) fn dimension(&self) -> usize {
        self.mean.len()
    }

    /// λ steps yₖ and the genotypes m + σ yₖ, drawn serially from `rng` (the only randomness of
    /// a generation).
    pub(super) fn sample(&self, rng: &mut impl Rng) -> (Vec<DVector<f64>>, Vec<Vec<f64>>) {
        let n = self.dimension();
        let b = DMatrix::from_column_slice(n, n, &self.b);
        let d = DVector::from_column_slice(&self.d);
        let mean = DVector::from_column_slice(&self.mean);
        let mut steps = Vec::with_capacity(self.lambda);
        let mut points = Vec::with_capacity(self.lambda);
        for _ in 0..self.lambda {
            let z: Vec<f64> = (0..n).map(|_| rng.sample::<f64, _>(StandardNormal)).collect();
            let y = &b * DVector::from_vec(z).component_mul(&d);
            let x = &mean + self.sigma * &y;
            points.push(x.as_slice().to_vec());
            steps.push(y);
        }
        (steps, points)
    }

    /// One update (module docs) from the steps ranked `order` (best first); `flat` applies the
    /// flat-fitness increase of σ. Returns the condition number of the new C (+∞ if it is not
    /// positive definite or its decomposition failed).
    pub(super) fn update(&mut self, p: &Strategy, steps: &[DVector<f64>], order: &[usize], flat: bool) -> f64 {
        let n = self.dimension();
        let b = DMatrix::from_column_slice(n, n, &self.b);
        let d = DVector::from_column_slice(&self.d);
        let mean = DVector::from_column_slice(&self.mean);

        let mut y_w = DVector::<f64>::zeros(n);
        for (w, &k) in p.weights.iter().zip(order) {
            y_w.axpy(*w, &steps[k], 1.0);
        }
        let new_mean = &mean + self.sigma * &y_w;
        let inv_sqrt_c_yw = &b * (b.transpose() * &y_w).component_div(&d);
        let mut ps = DVector::from_column_slice(&self.ps);
        ps = (1.0 - p.cs) * ps + (p.cs * (2.0 - p.cs) * p.mueff).sqrt() * inv_sqrt_c_yw;
        let ps_norm = ps.norm();
        let gen_f = (self.generation + 1) as f64;
        let hsig = ps_norm / (1.0 - (1.0 - p.cs).powf(2.0 * gen_f)).sqrt() < (1.4 + 2.0 / (n as f64 + 1.0)) * p.chi_n;
        let hsig_f = if hsig { 1.0 } else { 0.0 };
        let mut pc = DVector::from_column_slice(&self.pc);
        pc = (1.0 - p.cc) * pc + hsig_f * (p.cc * (2.0 - p.cc) * p.mueff).sqrt() * &y_w;
        let c_old = DMatrix::from_column_slice(n, n, &self.c);
        let mut rank_mu = DMatrix::<f64>::zeros(n, n);
        for (w, &k) in p.weights.iter().zip(order) {
            rank_mu.ger(*w, &steps[k], &steps[k], 1.0);
        }
        let rank_one = &pc * pc.transpose() + (1.0 - hsig_f) * p.cc * (2.0 - p.cc) * &c_old;
        let mut c = (1.0 - p.c1 - p.cmu) * &c_old + p.c1 * rank_one + p.cmu * rank_mu;
        c = 0.5 * (&c + c.transpose());
        let mut sigma = self.sigma * ((p.cs / p.ds) * (ps_norm / p.chi_n - 1.0)).min(1.0).exp();
        if flat {
            sigma *= (0.2 + p.cs / p.ds).exp();
        }

        let mut cond = f64::INFINITY;
        if c.iter().all(|v| v.is_finite())
            && let Some(eig) = SymmetricEigen::try_new(c.clone(), f64::EPSILON, 1000 + 100 * n)
        {
            let emin = eig.eigenvalues.min();
            let emax = eig.eigenvalues.max();
            if emin > 0.0 && emax.is_finite() {
                cond = emax / emin;
                self.b = eig.eigenvectors.as_slice().to_vec();
                self.d = eig.eigenvalues.iter().map(|e| e.sqrt()).collect();
            }
        }
        self.mean = new_mean.as_slice().to_vec();
        self.sigma = sigma;
        self.ps = ps.as_slice().to_vec();
        self.pc = pc.as_slice().to_vec();
        self.c = c.as_slice().to_vec();
        self.generation += 1;
        cond
    }
}
