//! Strategy parameters of the (μ/μ_w, λ)-CMA-ES from the dimension n and λ alone, with the
//! positive-weight defaults of Hansen's tutorial (arXiv:1604.00772) as pycma sets them:
//!
//! * μ = ⌊λ/2⌋ parents, raw weights w′ᵢ = ln((λ+1)/2) − ln i, wᵢ = w′ᵢ/Σw′, μ_eff = 1/Σwᵢ²;
//! * step-size path: c_σ = (μ_eff+2)/(n+μ_eff+5), damping d_σ = 1 + 2 max(0, √((μ_eff−1)/(n+1)) − 1) + c_σ;
//! * covariance path c_c = (4+μ_eff/n)/(n+4+2μ_eff/n), rank-one rate c₁ = 2/((n+1.3)²+μ_eff),
//!   rank-μ rate c_μ = min(1−c₁, 2(μ_eff−2+1/μ_eff)/((n+2)²+μ_eff));
//! * E‖N(0, I)‖ ≈ √n (1 − 1/(4n) + 1/(21n²)).

/// The weights and learning rates of one (n, λ).
pub(super) struct Strategy {
    pub(super) weights: Vec<f64>,
    pub(super) mueff: f64,
    pub(super) cs: f64,
    pub(super) ds: f64,
    pub(super) cc: f64,
    pub(super) c1: f64,
    pub(super) cmu: f64,
    pub(super) chi_n: f64,
}

impl Strategy {
    pub(super) fn new(n: usize, lambda: usize) -> Self {
        let nf = n as f64;
        let mu = lambda / 2;
        let half = ((lambda as f64) + 1.0) / 2.0;
        let raw: Vec<f64> = (1..=mu).map(|i| half.ln() - (i as f64).ln()).collect();
        let sum: f64 = raw.iter().sum();
        let weights: Vec<f64> = raw.iter().map(|w| w / sum).collect();
        let mueff = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
        let cs = (mueff + 2.0) / (nf + mueff + 5.0);
        let ds = 1.0 + 2.0 * (((mueff - 1.0) / (nf + 1.0)).sqrt() - 1.0).max(0.0) + cs;
        let cc = (4.0 + mueff / nf) / (nf + 4.0 + 2.0 * mueff / nf);
        let c1 = 2.0 / ((nf + 1.3).powi(2) + mueff);
        let cmu = (1.0 - c1).min(2.0 * (mueff - 2.0 + 1.0 / mueff) / ((nf + 2.0).powi(2) + mueff));
        let chi_n = nf.sqrt() * (1.0 - 1.0 / (4.0 * nf) + 1.0 / (21.0 * nf * nf));
        Strategy { weights, mueff, cs, ds, cc, c1, cmu, chi_n }
    }
}
