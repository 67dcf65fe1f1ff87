//! The three controllers of the paper, each decentralized (paper eqs. (2)-(5)): a
//! [`JointController`] is built for one joint and its only input is that joint's
//! [`JointSignals`], so it cannot read another joint's state.
//!
//! With e = q − q_d, ė = q̇ − q̇_d, the RBF estimate f̂ = ŴᵀΦ(q, q̇) and M_n the nominal inertia:
//!
//! PCC (7), (18), (22)-(24); asymmetric (13), (27)-(31) with F → F_a:
//! ```text
//! D = F − |e|,  r = c e / D + ė,  Θ = c ė / D,  Λ = c e (ṡ − Ḟ) / D²      (ṡ ≈ d|e|/dt)
//! u = M_n [ −f̂ − k r + q̈_d − Θ − Λ − σ̂ r / (|r| + ς) ]
//! ```
//! SMC (43)-(44), with the −c ė term the printed (44) omits:
//! ```text
//! r = c e + ė,   u = M_n [ −f̂ − k r − c ė + q̈_d − σ̂ r/(|r| + ς) − γ_s sat(r/φ) ]
//! ```
//! FSMC (45)-(48), continuous finite-time terminal sliding mode:
//! ```text
//! s = e + β sig(ė)^γ,  u = M_n [ q̈_d − f̂ − sig(ė)^{2−γ}/(βγ) − σ̂ s/(|s| + ς) ] − k1 s − k2 sig(s)^ζ
//! ```
//! Adaptive laws (23)-(24), driven by the controller's r (or s):
//! ```text
//! Ŵ̇ = Γ (r Φ − η′ Ŵ),   σ̂̇ = η_σ ( r² / (|r| + ς) − η′_σ σ̂ )
//! ```

use serde::{Deserialize, Serialize};

use crate::check;
use crate::error::Error;
use crate::funnel::{Funnel, FunnelAt, FunnelConfig};
use crate::rbf::{Rbf, RbfLayout};

/// Everything a decentralized controller of joint i may read (measured q_i, q̇_i).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointSignals {
    /// Time (s).
    pub t: f64,
    /// Measured q_i (rad).
    pub q: f64,
    /// Measured q̇_i (rad/s).
    pub dq: f64,
    /// q_d,i (rad).
    pub qd: f64,
    /// q̇_d,i (rad/s).
    pub dqd: f64,
    /// q̈_d,i (rad/s²).
    pub ddqd: f64,
}

/// How PCC approximates ṡ = d|e|/dt in Λ.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SdotVariant {
    /// |ė|, the paper's Assumption 1 (default, for reproduction).
    #[default]
    Paper,
    /// sgn(e) ė, the exact derivative.
    Exact,
}

/// Adaptive-law constants shared by both joints (paper symbols).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptationConfig {
    /// Γ, the RBF learning rate.
    pub gamma: f64,
    /// η′, the weight leakage.
    pub eta: f64,
    /// η_σ, the robust-gain rate.
    pub eta_sigma: f64,
    /// η′_σ, the robust-gain leakage.
    pub eta_sigma_prime: f64,
    /// ς in r/(|r| + ς).
    #[serde(default = "default_varsigma")]
    pub varsigma: f64,
    /// σ̂(0).
    #[serde(default)]
    pub sigma_hat0: f64,
}

fn default_varsigma() -> f64 {
    0.01
}

impl AdaptationConfig {
    pub(crate) fn validate(&self, path: &str) -> Result<(), Error> {
        check::non_negative(format_args!("{path}.gamma"), self.gamma)?;
        check::non_negative(format_args!("{path}.eta"), self.eta)?;
        check::non_negative(format_args!("{path}.eta_sigma"), self.eta_sigma)?;
        check::non_negative(format_args!("{path}.eta_sigma_prime"), self.eta_sigma_prime)?;
        check::positive(format_args!("{path}.varsigma"), self.varsigma)?;
        check::non_negative(format_args!("{path}.sigma_hat0"), self.sigma_hat0)?;
        Ok(())
    }
}

/// RBF networks of both joints: the default rule of `docs/decisions.md` D-3 (a `size` grid sized
/// from the reference and funnel), or explicit layouts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RbfConfig {
    /// Grid size [n_q, n_q̇] of the default rule.
    #[serde(default = "default_size")]
    pub size: [usize; 2],
    /// Explicit layouts per joint; filled by the default rule when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<[RbfLayout; 2]>,
}

fn default_size() -> [usize; 2] {
    [5, 5]
}

impl Default for RbfConfig {
    fn default() -> Self {
        Self { size: default_size(), joints: None }
    }
}

/// Parts every feedback controller has (borrowed view).
#[derive(Clone, Copy, Debug)]
pub struct Common<'a> {
    pub adaptation: &'a AdaptationConfig,
    pub rbf: &'a RbfConfig,
    pub nominal_inertia: &'a Option<[f64; 2]>,
}

/// `[controller]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ControllerConfig {
    /// Prescribed-performance controller.
    Pcc {
        /// c, the coefficient inside r.
        c: [f64; 2],
        /// k, the feedback gain on r.
        k: [f64; 2],
        /// ṡ variant.
        #[serde(default)]
        sdot: SdotVariant,
        /// The funnel the controller enforces; default: the spec funnel `[funnel]`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        funnel: Option<FunnelConfig>,
        /// Adaptive laws.
        adaptation: AdaptationConfig,
        /// RBF networks.
        #[serde(default)]
        rbf: RbfConfig,
        /// M_n per joint (kg·m²); default: M_ii of the nominal plant at q_d(0).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        nominal_inertia: Option<[f64; 2]>,
    },
    /// Sliding-mode baseline.
    Smc {
        c: [f64; 2],
        k: [f64; 2],
        /// γ_s of the switching term γ_s sat(r/φ) (0: off, as in the paper).
        #[serde(default)]
        switching_gain: [f64; 2],
        /// Boundary layer φ of sat(r/φ).
        #[serde(default = "default_layer")]
        boundary_layer: [f64; 2],
        /// Adaptive laws.
        adaptation: AdaptationConfig,
        /// RBF networks.
        #[serde(default)]
        rbf: RbfConfig,
        /// M_n per joint (kg·m²); default: M_ii of the nominal plant at q_d(0).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        nominal_inertia: Option<[f64; 2]>,
    },
    /// Finite-time terminal sliding-mode baseline.
    Fsmc {
        beta: [f64; 2],
        /// γ, 1 < γ < 2.
        gamma: [f64; 2],
        /// ζ, 0 < ζ < 1.
        zeta: [f64; 2],
        /// k1 (N·m per unit s).
        k1: [f64; 2],
        /// k2 (N·m per unit s^ζ).
        k2: [f64; 2],
        /// Adaptive laws.
        adaptation: AdaptationConfig,
        /// RBF networks.
        #[serde(default)]
        rbf: RbfConfig,
        /// M_n per joint (kg·m²); default: M_ii of the nominal plant at q_d(0).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        nominal_inertia: Option<[f64; 2]>,
    },
    /// Replays a torque table with a zero-order hold.
    OpenLoop {
        /// CSV file with columns t,tau1,tau2 (read by the binaries, not by this library).
        #[serde(default)]
        torque_table: String,
        /// The table itself, filled by whoever loads `torque_table` (or by an API caller).
        #[serde(skip)]
        samples: Vec<[f64; 3]>,
    },
}

fn default_layer() -> [f64; 2] {
    [0.01; 2]
}

impl ControllerConfig {
    /// Short name for reports.
    pub fn name(&self) -> &'static str {
        match self {
            ControllerConfig::Pcc { .. } => "pcc",
            ControllerConfig::Smc { .. } => "smc",
            ControllerConfig::Fsmc { .. } => "fsmc",
            ControllerConfig::OpenLoop { .. } => "open_loop",
        }
    }

    /// The shared feedback parts, if this is a feedback controller.
    pub fn common(&self) -> Option<Common<'_>> {
        match self {
            ControllerConfig::Pcc { adaptation, rbf, nominal_inertia, .. }
            | ControllerConfig::Smc { adaptation, rbf, nominal_inertia, .. }
            | ControllerConfig::Fsmc { adaptation, rbf, nominal_inertia, .. } => {
                Some(Common { adaptation, rbf, nominal_inertia })
            }
            ControllerConfig::OpenLoop { .. } => None,
        }
    }

    /// Mutable access to the RBF layouts and nominal inertia (filled in by resolution).
    /// Forget the parts derived from the reference (the RBF layout and M_n), so that resolving
    /// the config derives them again from its (possibly changed) reference. A changed reference
    /// of the uncertainty set does this ([`crate::Deviation::apply`]), and the tuner writes its
    /// `tuned.toml` this way: the layout follows whatever reference the config is run with.
    pub fn follow_reference(&mut self) {
        if let Some((rbf, mn)) = self.resolvable_mut() {
            rbf.joints = None;
            *mn = None;
        }
    }

    pub(crate) fn resolvable_mut(&mut self) -> Option<(&mut RbfConfig, &mut Option<[f64; 2]>)> {
        match self {
            ControllerConfig::Pcc { rbf, nominal_inertia, .. }
            | ControllerConfig::Smc { rbf, nominal_inertia, .. }
            | ControllerConfig::Fsmc { rbf, nominal_inertia, .. } => Some((rbf, nominal_inertia)),
            ControllerConfig::OpenLoop { .. } => None,
        }
    }

    /// The grid size is needed (and checked) before the default RBF rule runs.
    pub(crate) fn validate_rbf_size(&self, path: &str) -> Result<(), Error> {
        match self.common() {
            Some(c) if c.rbf.size.iter().any(|&n| n == 0 || n > 64) => {
                Err(Error::invalid(format!("{path}.rbf.size"), format!("{:?}", c.rbf.size), "1..=64 per input"))
            }
            _ => Ok(()),
        }
    }

    pub(crate) fn validate(&self, path: &str) -> Result<(), Error> {
        match self {
            ControllerConfig::Pcc { c, k, funnel, .. } => {
                check::positive2(format_args!("{path}.c"), *c)?;
                check::positive2(format_args!("{path}.k"), *k)?;
                if let Some(f) = funnel {
                    f.validate(&format!("{path}.funnel"))?;
                }
            }
            ControllerConfig::Smc { c, k, switching_gain, boundary_layer, .. } => {
                check::positive2(format_args!("{path}.c"), *c)?;
                check::positive2(format_args!("{path}.k"), *k)?;
                check::non_negative2(format_args!("{path}.switching_gain"), *switching_gain)?;
                check::positive2(format_args!("{path}.boundary_layer"), *boundary_layer)?;
            }
            ControllerConfig::Fsmc { beta, gamma, zeta, k1, k2, .. } => {
                check::positive2(format_args!("{path}.beta"), *beta)?;
                for i in 0..2 {
                    check::open_interval(format_args!("{path}.gamma[{}]", i + 1), gamma[i], 1.0, 2.0)?;
                    check::open_interval(format_args!("{path}.zeta[{}]", i + 1), zeta[i], 0.0, 1.0)?;
                }
                check::positive2(format_args!("{path}.k1"), *k1)?;
                check::non_negative2(format_args!("{path}.k2"), *k2)?;
            }
            ControllerConfig::OpenLoop { torque_table, samples } => {
                if samples.is_empty() {
                    return Err(Error::invalid(
                        format!("{path}.torque_table"),
                        format!("{torque_table:?}"),
                        "a CSV with columns t,tau1,tau2 and at least one row (loaded by the caller)",
                    ));
                }
                for (row, s) in samples.iter().enumerate() {
                    check::all_finite(format_args!("{path}.torque_table row {}", row + 1), s)?;
                    if row > 0 && !(s[0] > samples[row - 1][0]) {
                        return Err(Error::invalid(
                            format!("{path}.torque_table row {} t", row + 1),
                            s[0],
                            format!("strictly greater than the previous t = {}", samples[row - 1][0]),
                        ));
                    }
                }
            }
        }
        self.validate_rbf_size(path)?;
        if let Some(common) = self.common() {
            common.adaptation.validate(&format!("{path}.adaptation"))?;
            if let Some(layouts) = &common.rbf.joints {
                for (i, l) in layouts.iter().enumerate() {
                    l.validate(&format!("{path}.rbf.joints[{}]", i + 1))?;
                }
            }
            if let Some(mn) = common.nominal_inertia {
                check::positive2(format_args!("{path}.nominal_inertia"), *mn)?;
            }
        }
        Ok(())
    }
}

/// The control law of one joint with its gains.
#[derive(Clone, Debug, PartialEq)]
pub enum Law {
    Pcc { c: f64, k: f64, sdot: SdotVariant, funnel: Funnel },
    Smc { c: f64, k: f64, switching_gain: f64, boundary_layer: f64 },
    Fsmc { beta: f64, gamma: f64, zeta: f64, k1: f64, k2: f64 },
}

impl Law {
    /// A PCC's funnel.
    pub(crate) fn funnel(&self) -> Option<&Funnel> {
        match self {
            Law::Pcc { funnel, .. } => Some(funnel),
            Law::Smc { .. } | Law::Fsmc { .. } => None,
        }
    }
}

/// Adaptive-law constants of one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Adaptation {
    pub gamma: f64,
    pub eta: f64,
    pub eta_sigma: f64,
    pub eta_sigma_prime: f64,
    pub varsigma: f64,
}

impl From<&AdaptationConfig> for Adaptation {
    fn from(a: &AdaptationConfig) -> Self {
        Self {
            gamma: a.gamma,
            eta: a.eta,
            eta_sigma: a.eta_sigma,
            eta_sigma_prime: a.eta_sigma_prime,
            varsigma: a.varsigma,
        }
    }
}

crate::lanes::soa! {
    /// [`Adaptation`]s on SIMD lanes.
    pub(crate) struct AdaptationLanes of Adaptation { gamma, eta, eta_sigma, eta_sigma_prime, varsigma; pairs: }
}

/// What a joint controller computed at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointOutput {
    /// Torque command u_i (N·m).
    pub u: f64,
    /// Driving signal r (PCC, SMC) or s (FSMC).
    pub r: f64,
    /// RBF estimate f̂ = ŴᵀΦ.
    pub f_hat: f64,
    /// σ̂̇.
    pub dsigma: f64,
}

/// PCC is undefined once the error reaches its funnel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Singular {
    /// The error e (rad).
    pub error: f64,
    /// The bound F_a it reached (rad).
    pub bound: f64,
}

/// sig(x)^p = |x|^p sgn(x).
#[inline]
fn sig(x: f64, p: f64) -> f64 {
    x.abs().powf(p).copysign(x)
}

/// The decentralized controller of one joint: law, nominal inertia, RBF network.
#[derive(Clone, Debug)]
pub struct JointController {
    pub law: Law,
    /// M_n,i (kg·m²).
    pub nominal_inertia: f64,
    pub adaptation: Adaptation,
    pub(crate) rbf: Rbf,
    phi: Vec<f64>,
}

impl JointController {
    pub fn new(law: Law, nominal_inertia: f64, adaptation: Adaptation, layout: &RbfLayout) -> Self {
        let rbf = Rbf::new(layout);
        let phi = vec![0.0; rbf.len()];
        Self { law, nominal_inertia, adaptation, rbf, phi }
    }

    /// Number of RBF weights.
    pub fn units(&self) -> usize {
        self.phi.len()
    }

    /// The control law and the adaptive laws at one instant: returns u and σ̂̇, writes Ŵ̇ into
    /// `dw`. `w` = Ŵ and `sigma_hat` = σ̂ are the adaptive states. Allocation-free.
    #[inline]
    pub fn evaluate(
        &mut self,
        s: &JointSignals,
        w: &[f64],
        sigma_hat: f64,
        dw: &mut [f64],
    ) -> Result<JointOutput, Singular> {
        self.features(s.q, s.dq);
        self.respond(s, w, sigma_hat, dw, |f, e| f.bound(s.t, e))
    }

    /// Φ(q, q̇), the first part of [`JointController::evaluate`].
    #[inline]
    pub(crate) fn features(&mut self, q: f64, dq: f64) {
        self.rbf.eval(q, dq, &mut self.phi);
    }

    /// The rest of [`JointController::evaluate`], after [`JointController::features`] of s.q,
    /// s.dq, with a PCC's funnel at s.t given: the same bits.
    #[inline]
    pub(crate) fn evaluate_features(
        &self,
        s: &JointSignals,
        funnel: &FunnelAt,
        w: &[f64],
        sigma_hat: f64,
        dw: &mut [f64],
    ) -> Result<JointOutput, Singular> {
        self.respond(s, w, sigma_hat, dw, |_, e| funnel.bound(e))
    }

    #[inline(always)]
    fn respond(
        &self,
        s: &JointSignals,
        w: &[f64],
        sigma_hat: f64,
        dw: &mut [f64],
        bound: impl FnOnce(&Funnel, f64) -> (f64, f64),
    ) -> Result<JointOutput, Singular> {
        let f_hat: f64 = w.iter().zip(&self.phi).map(|(w, p)| w * p).sum();
        let a = self.adaptation;
        let out = law_output(&self.law, self.nominal_inertia, &a, s, f_hat, sigma_hat, bound);
        if out.refused {
            return Err(Singular { error: s.q - s.qd, bound: out.bound });
        }
        let r = out.r;
        for ((dw, w), p) in dw.iter_mut().zip(w).zip(&self.phi) {
            *dw = weight_rate(&a, r, *p, *w);
        }
        Ok(JointOutput { u: out.u, r, f_hat, dsigma: sigma_rate(&a, r, sigma_hat) })
    }
}

/// What a law computed at one instant (before the adaptive laws).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct LawOutput {
    pub u: f64,
    pub r: f64,
    /// A PCC refused the state: |e| ≥ F_a = `bound`, and `u`, `r` are meaningless.
    pub refused: bool,
    pub bound: f64,
}

/// The control law u, r of one joint from its signals, RBF estimate f̂ and σ̂, a PCC's
/// (F_a, Ḟ_a) from `bound(funnel, e)` (`funnel.bound(s.t, e)`, or values the scalar tick computed
/// at its start). Free of branches but the law's kind (a PCC's refusal is a flag, not an early
/// return), so that a loop over SIMD lanes of one law vectorises; [`JointController::evaluate`]
/// and the batched engine both call it, which is what makes a lane's numbers a single rollout's.
#[inline(always)]
pub(crate) fn law_output(
    law: &Law,
    mn: f64,
    a: &Adaptation,
    s: &JointSignals,
    f_hat: f64,
    sigma_hat: f64,
    bound: impl FnOnce(&Funnel, f64) -> (f64, f64),
) -> LawOutput {
    let e = s.q - s.qd;
    let de = s.dq - s.dqd;
    let (u, r, refused, bound) = match *law {
        Law::Pcc { c, k, sdot, funnel } => {
            let (f, df) = bound(&funnel, e);
            let d = f - e.abs();
            let refused = !(d > 0.0);
            let r = c * e / d + de;
            let theta = c * de / d;
            let sdot = match sdot {
                SdotVariant::Paper => de.abs(),
                SdotVariant::Exact => {
                    if e > 0.0 {
                        de
                    } else if e < 0.0 {
                        -de
                    } else {
                        0.0
                    }
                }
            };
            let lambda = c * e * (sdot - df) / (d * d);
            let robust = sigma_hat * r / (r.abs() + a.varsigma);
            (mn * (-f_hat - k * r + s.ddqd - theta - lambda - robust), r, refused, f)
        }
        Law::Smc { c, k, switching_gain, boundary_layer } => {
            let r = c * e + de;
            let robust = sigma_hat * r / (r.abs() + a.varsigma);
            let switching = switching_gain * (r / boundary_layer).clamp(-1.0, 1.0);
            (mn * (-f_hat - k * r - c * de + s.ddqd - robust - switching), r, false, 0.0)
        }
        Law::Fsmc { beta, gamma, zeta, k1, k2 } => {
            let sv = e + beta * sig(de, gamma);
            let robust = sigma_hat * sv / (sv.abs() + a.varsigma);
            let inner = s.ddqd - f_hat - sig(de, 2.0 - gamma) / (beta * gamma) - robust;
            (mn * inner - k1 * sv - k2 * sig(sv, zeta), sv, false, 0.0)
        }
    };
    LawOutput { u, r, refused, bound }
}

/// Ŵ̇ of one unit (23): Γ (r φ − η Ŵ).
#[inline(always)]
pub(crate) fn weight_rate(a: &Adaptation, r: f64, phi: f64, w: f64) -> f64 {
    a.gamma * (r * phi - a.eta * w)
}

/// σ̂̇ (24): η_σ (r² / (|r| + ς) − η'_σ σ̂).
#[inline(always)]
pub(crate) fn sigma_rate(a: &Adaptation, r: f64, sigma_hat: f64) -> f64 {
    a.eta_sigma * (r * r / (r.abs() + a.varsigma) - a.eta_sigma_prime * sigma_hat)
}
