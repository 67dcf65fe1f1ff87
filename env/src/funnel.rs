//! Prescribed-performance funnels, paper eqs. (8)-(11).
//!
//! Symmetric: F(t) = (ρ0 − ρ∞) e^{−a t} + ρ∞ and the requirement |e(t)| < F(t).
//! Asymmetric: an upper bound F_p for e ≥ 0 and a lower bound F_n for e < 0, each of the same
//! form; the active bound is F_a = F_p if e ≥ 0 else F_n.

use serde::{Deserialize, Serialize};

use crate::check;
use crate::error::Error;
use crate::lanes::{LANES, Lanes};
use crate::math;

/// One exponential bound F(t) = (ρ0 − ρ∞) e^{−a t} + ρ∞.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Envelope {
    /// Initial width ρ0 (rad).
    pub rho0: f64,
    /// Final width ρ∞ (rad), 0 < ρ∞ ≤ ρ0.
    pub rho_inf: f64,
    /// Decay rate a (1/s).
    pub decay: f64,
}

impl Envelope {
    /// F(t).
    #[inline(always)]
    pub fn value(&self, t: f64) -> f64 {
        (self.rho0 - self.rho_inf) * math::exp(-self.decay * t) + self.rho_inf
    }

    /// F(t) and Ḟ(t) = −a (ρ0 − ρ∞) e^{−a t}, sharing the exponential.
    #[inline(always)]
    pub fn value_rate(&self, t: f64) -> (f64, f64) {
        self.value_rate_decayed(math::exp(-self.decay * t))
    }

    /// [`Envelope::value_rate`] from `decayed` = e^{−a t}, so that envelopes of one rate a can
    /// share one exponential.
    #[inline(always)]
    fn value_rate_decayed(&self, decayed: f64) -> (f64, f64) {
        let x = (self.rho0 - self.rho_inf) * decayed;
        (x + self.rho_inf, -self.decay * x)
    }

    /// True when this envelope lies inside `outer` for all t ≥ 0 (used by the tuner: a
    /// controller's funnel must not ask for less than the specification).
    ///
    /// The difference d(t) = F_outer(t) − F_self(t) = A e^{−αt} − B e^{−βt} + (ρ∞,o − ρ∞,s) is
    /// checked at t = 0, t → ∞ and at its only interior stationary point (where it exists).
    pub fn inside(&self, outer: &Envelope) -> bool {
        let d = |t: f64| outer.value(t) - self.value(t);
        if d(0.0) < 0.0 || outer.rho_inf < self.rho_inf {
            return false;
        }
        let (a, al) = (outer.rho0 - outer.rho_inf, outer.decay);
        let (b, be) = (self.rho0 - self.rho_inf, self.decay);
        // d'(t) = −a α e^{−αt} + b β e^{−βt} = 0  ⇔  t* = ln(aα / (bβ)) / (α − β).
        if a > 0.0 && b > 0.0 && (al - be).abs() > 0.0 {
            let t_star = ((a * al) / (b * be)).ln() / (al - be);
            if t_star > 0.0 && d(t_star) < 0.0 {
                return false;
            }
        }
        true
    }
}

crate::lanes::soa! {
    /// [`Envelope`]s on SIMD lanes.
    pub(crate) struct EnvelopeLanes of Envelope { rho0, rho_inf, decay; pairs: }
}

/// The spec funnels of a batch on SIMD lanes, per joint: both sides' envelopes (a symmetric
/// funnel's in both, which gives [`Funnel::sides`]' bits: it evaluates its one envelope once).
#[derive(Clone, Debug, Default)]
pub(crate) struct SidesLanes {
    upper: [EnvelopeLanes; 2],
    lower: [EnvelopeLanes; 2],
}

impl SidesLanes {
    pub(crate) fn set(&mut self, l: usize, funnels: &[Funnel; 2]) {
        for (i, f) in funnels.iter().enumerate() {
            let (u, d) = match *f {
                Funnel::Symmetric { envelope } => (envelope, envelope),
                Funnel::Asymmetric { upper, lower } => (upper, lower),
            };
            self.upper[i].set(l, &u);
            self.lower[i].set(l, &d);
        }
    }

    /// Each joint's funnel at each lane's time: `[joint][lane]`, with the bits of [`Funnel::at`].
    /// One exponential per lane and envelope, in a loop the compiler can vectorise; a side whose
    /// envelopes are the other side's on every lane (a symmetric funnel) reuses its values.
    #[inline(always)]
    pub(crate) fn at(&self, t: &Lanes) -> [[FunnelAt; LANES]; 2] {
        let side = |e: &EnvelopeLanes| -> [(f64, f64); LANES] {
            let mut decayed = [0.0; LANES];
            for l in 0..LANES {
                decayed[l] = math::exp(-e.decay[l] * t[l]);
            }
            std::array::from_fn(|l| {
                // `Envelope::value_rate_decayed`, lane by lane.
                let x = (e.rho0[l] - e.rho_inf[l]) * decayed[l];
                (x + e.rho_inf[l], -e.decay[l] * x)
            })
        };
        let same = |a: &EnvelopeLanes, b: &EnvelopeLanes| {
            let bits = |x: &Lanes| x.map(f64::to_bits);
            bits(&a.rho0) == bits(&b.rho0) && bits(&a.rho_inf) == bits(&b.rho_inf) && bits(&a.decay) == bits(&b.decay)
        };
        let mut out = [[FunnelAt::default(); LANES]; 2];
        for i in 0..2 {
            let upper = side(&self.upper[i]);
            let lower = if same(&self.upper[i], &self.lower[i]) { upper } else { side(&self.lower[i]) };
            for l in 0..LANES {
                out[i][l] = FunnelAt { upper: upper[l], lower: lower[l] };
            }
        }
        out
    }
}

/// A funnel's two sides at one instant, (F, Ḟ) each: all of it that depends on t alone, which a
/// tick computes before its measurement, off the chain of operations that leads to the torque.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct FunnelAt {
    /// (F_p, Ḟ_p).
    pub(crate) upper: (f64, f64),
    /// (F_n, Ḟ_n).
    pub(crate) lower: (f64, f64),
}

impl FunnelAt {
    /// [`Funnel::bound`] at this instant.
    #[inline(always)]
    pub(crate) fn bound(&self, e: f64) -> (f64, f64) {
        if e >= 0.0 { self.upper } else { self.lower }
    }

    /// [`Funnel::sides`] at this instant.
    #[inline(always)]
    pub(crate) fn sides(&self) -> (f64, f64) {
        (self.upper.0, self.lower.0)
    }
}

/// The funnel of one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Funnel {
    /// |e| < F(t).
    Symmetric { envelope: Envelope },
    /// −F_n(t) < e < F_p(t).
    Asymmetric { upper: Envelope, lower: Envelope },
}

impl Funnel {
    /// The active bound and its rate on the side the error is on (F_a, Ḟ_a of eq. (13)).
    #[inline(always)]
    pub fn bound(&self, t: f64, e: f64) -> (f64, f64) {
        match self {
            Funnel::Symmetric { envelope } => envelope.value_rate(t),
            Funnel::Asymmetric { upper, lower } => {
                if e >= 0.0 {
                    upper.value_rate(t)
                } else {
                    lower.value_rate(t)
                }
            }
        }
    }

    /// Both sides (F_p, F_n) at time t; one exponential for a symmetric funnel.
    #[inline]
    pub fn sides(&self, t: f64) -> (f64, f64) {
        match self {
            Funnel::Symmetric { envelope } => {
                let f = envelope.value(t);
                (f, f)
            }
            Funnel::Asymmetric { upper, lower } => (upper.value(t), lower.value(t)),
        }
    }

    /// Both sides at t with the bits of [`Funnel::bound`] and [`Funnel::sides`]; `decayed` is
    /// e^{−a t} for a = [`Funnel::decay`], when the caller has it already.
    #[inline(always)]
    pub(crate) fn at(&self, t: f64, decayed: Option<f64>) -> FunnelAt {
        let side = |e: &Envelope| e.value_rate_decayed(decayed.unwrap_or_else(|| math::exp(-e.decay * t)));
        match self {
            Funnel::Symmetric { envelope } => {
                let s = side(envelope);
                FunnelAt { upper: s, lower: s }
            }
            Funnel::Asymmetric { upper, lower } => FunnelAt { upper: side(upper), lower: side(lower) },
        }
    }

    /// The decay rate of every envelope of this funnel, if they share one.
    pub(crate) fn decay(&self) -> Option<f64> {
        match self {
            Funnel::Symmetric { envelope } => Some(envelope.decay),
            Funnel::Asymmetric { upper, lower } => {
                (upper.decay.to_bits() == lower.decay.to_bits()).then_some(upper.decay)
            }
        }
    }

    /// Largest initial width of either side (the RBF range rule uses it, `docs/decisions.md` D-3).
    pub fn max_rho0(&self) -> f64 {
        match self {
            Funnel::Symmetric { envelope } => envelope.rho0,
            Funnel::Asymmetric { upper, lower } => upper.rho0.max(lower.rho0),
        }
    }

    /// Decay rate used by the RBF velocity range rule (the faster side for an asymmetric funnel).
    pub fn max_decay(&self) -> f64 {
        match self {
            Funnel::Symmetric { envelope } => envelope.decay,
            Funnel::Asymmetric { upper, lower } => upper.decay.max(lower.decay),
        }
    }

    /// This funnel lies inside `outer` for all t ≥ 0, side by side.
    pub fn inside(&self, outer: &Funnel) -> bool {
        let sides = |f: &Funnel| match *f {
            Funnel::Symmetric { envelope } => (envelope, envelope),
            Funnel::Asymmetric { upper, lower } => (upper, lower),
        };
        let (su, sl) = sides(self);
        let (ou, ol) = sides(outer);
        su.inside(&ou) && sl.inside(&ol)
    }
}

/// The rules of joint `j`'s envelope of one side (`path.rho0[j]`, …): 0 < ρ∞ ≤ ρ0 < ∞, a > 0.
pub(crate) fn check_envelope(path: &str, j: usize, e: &Envelope) -> Result<(), Error> {
    check::positive(format_args!("{path}.rho_inf[{j}]"), e.rho_inf)?;
    if !(e.rho0 >= e.rho_inf && e.rho0.is_finite()) {
        return Err(Error::invalid(
            format!("{path}.rho0[{j}]"),
            e.rho0,
            format!("finite and ≥ rho_inf[{j}] = {}", e.rho_inf),
        ));
    }
    check::positive(format_args!("{path}.decay[{j}]"), e.decay)
}

/// Both joints' envelopes of one side, as written in a config: `rho0 = [ρ0,1, ρ0,2]`, ...
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvelopeConfig {
    /// Initial widths ρ0 per joint (rad).
    pub rho0: [f64; 2],
    /// Final widths ρ∞ per joint (rad), 0 < ρ∞ ≤ ρ0.
    pub rho_inf: [f64; 2],
    /// Decay rates a per joint (1/s).
    pub decay: [f64; 2],
}

impl EnvelopeConfig {
    fn joint(&self, i: usize) -> Envelope {
        Envelope { rho0: self.rho0[i], rho_inf: self.rho_inf[i], decay: self.decay[i] }
    }

    fn validate(&self, path: &str) -> Result<(), Error> {
        (0..2).try_for_each(|i| check_envelope(path, i + 1, &self.joint(i)))
    }
}

/// A funnel for both joints, as written in a config (`[funnel]`, `[controller.funnel]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FunnelConfig {
    /// |e_i| < F_i(t).
    Symmetric { rho0: [f64; 2], rho_inf: [f64; 2], decay: [f64; 2] },
    /// −F_n,i(t) < e_i < F_p,i(t).
    Asymmetric { upper: EnvelopeConfig, lower: EnvelopeConfig },
}

impl FunnelConfig {
    /// The per-joint funnels.
    pub fn joints(&self) -> [Funnel; 2] {
        match self {
            FunnelConfig::Symmetric { rho0, rho_inf, decay } => [0, 1].map(|i| Funnel::Symmetric {
                envelope: Envelope { rho0: rho0[i], rho_inf: rho_inf[i], decay: decay[i] },
            }),
            FunnelConfig::Asymmetric { upper, lower } => {
                [0, 1].map(|i| Funnel::Asymmetric { upper: upper.joint(i), lower: lower.joint(i) })
            }
        }
    }

    pub(crate) fn validate(&self, path: &str) -> Result<(), Error> {
        match self {
            FunnelConfig::Symmetric { rho0, rho_inf, decay } => {
                EnvelopeConfig { rho0: *rho0, rho_inf: *rho_inf, decay: *decay }.validate(path)
            }
            FunnelConfig::Asymmetric { upper, lower } => {
                upper.validate(&format!("{path}.upper"))?;
                lower.validate(&format!("{path}.lower"))
            }
        }
    }
}
