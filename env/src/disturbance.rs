//! Disturbance torques F_d(t) (they enter eq. (1) on the left: M q̈ + … + F_d = τ).
//!
//! A sum of user sinusoids (the paper's F_d = [0.2 sin 2t, 0.1 cos 3t] N·m is two of them) plus
//! optional seeded band-limited noise, realised as a random-phase multisine: K tones at
//! frequencies drawn uniformly in (0, f_max], equal amplitudes scaled so that the standard
//! deviation is `std`. It is exactly band-limited and a smooth function of t, so adaptive
//! integrators and the sampled loop see the same signal.

use std::ops::IndexMut;

use pulp::Simd;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use serde::{Deserialize, Serialize};

use crate::check;
use crate::error::Error;
use crate::lanes::{LANES, Lanes, Vectors};
use crate::math;

/// One term A sin(ω t + φ) on one joint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sinusoid {
    /// Joint 1 or 2.
    pub joint: usize,
    /// Amplitude A (N·m).
    pub amplitude: f64,
    /// ω (rad/s).
    pub omega: f64,
    /// φ (rad).
    #[serde(default)]
    pub phase: f64,
}

/// Band-limited noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    /// Standard deviation per joint (N·m).
    pub std: [f64; 2],
    /// Highest frequency f_max (Hz).
    pub bandwidth_hz: f64,
    /// Number of tones K per joint.
    #[serde(default = "default_tones")]
    pub tones: usize,
}

fn default_tones() -> usize {
    32
}

/// `[disturbance]` section. Empty (the default) means no disturbance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisturbanceConfig {
    /// Scale applied to every term (the tuner's "disturbance amplitude" perturbation).
    pub scale: f64,
    /// Sinusoidal terms.
    pub sines: Vec<Sinusoid>,
    /// Optional seeded band-limited noise (seeded from `sim.seed`).
    pub noise: Option<NoiseConfig>,
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        Self { scale: 1.0, sines: Vec::new(), noise: None }
    }
}

impl DisturbanceConfig {
    /// The paper's disturbance F_d = [0.2 sin 2t, 0.1 cos 3t] N·m.
    pub fn paper() -> Self {
        Self {
            scale: 1.0,
            sines: vec![
                Sinusoid { joint: 1, amplitude: 0.2, omega: 2.0, phase: 0.0 },
                Sinusoid { joint: 2, amplitude: 0.1, omega: 3.0, phase: std::f64::consts::FRAC_PI_2 },
            ],
            noise: None,
        }
    }

    pub(crate) fn validate(&self, path: &str) -> Result<(), Error> {
        check::finite(format_args!("{path}.scale"), self.scale)?;
        for (k, s) in self.sines.iter().enumerate() {
            if s.joint != 1 && s.joint != 2 {
                return Err(Error::invalid(format!("{path}.sines[{}].joint", k + 1), s.joint, "1 or 2"));
            }
            check::finite(format_args!("{path}.sines[{}].amplitude", k + 1), s.amplitude)?;
            check::finite(format_args!("{path}.sines[{}].omega", k + 1), s.omega)?;
            check::finite(format_args!("{path}.sines[{}].phase", k + 1), s.phase)?;
        }
        if let Some(n) = &self.noise {
            check::non_negative(format_args!("{path}.noise.std[1]"), n.std[0])?;
            check::non_negative(format_args!("{path}.noise.std[2]"), n.std[1])?;
            check::positive(format_args!("{path}.noise.bandwidth_hz"), n.bandwidth_hz)?;
            if n.tones == 0 || n.tones > 4096 {
                return Err(Error::invalid(format!("{path}.noise.tones"), n.tones, "1..=4096"));
            }
        }
        Ok(())
    }
}

/// A disturbance's sinusoids, (joint index, A, ω, φ): the configured `sines` (joint from 1) scaled
/// by `scale`, then, for `noise = (std per joint, bandwidth_hz, tones)`, each joint's tones drawn
/// from the stream of `seed` joint by joint, tone by tone; zero amplitudes dropped. The 2-link
/// and the n-joint loops build theirs here, so the same config and seed are the same forces.
pub(crate) fn terms(
    scale: f64,
    sines: &[Sinusoid],
    noise: Option<(&[f64], f64, usize)>,
    seed: u64,
) -> Vec<(usize, f64, f64, f64)> {
    let mut terms: Vec<_> = sines.iter().map(|s| (s.joint - 1, scale * s.amplitude, s.omega, s.phase)).collect();
    if let Some((std, bandwidth_hz, tones)) = noise {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xd157_0000);
        // A sum of K tones of amplitude A with independent phases has variance K A²/2.
        for (i, std) in std.iter().enumerate() {
            let a = scale * std * (2.0 / tones as f64).sqrt();
            for _ in 0..tones {
                let f: f64 = bandwidth_hz * (1.0 - rng.random::<f64>());
                let phi = std::f64::consts::TAU * rng.random::<f64>();
                terms.push((i, a, std::f64::consts::TAU * f, phi));
            }
        }
    }
    terms.retain(|t| t.1 != 0.0);
    terms
}

/// Adds the `terms` at t0, t0 + δ, … to `out` (one entry per instant, indexed by joint),
/// rotating each term's phasor by ωδ (`rotation`: (sin ωδ, cos ωδ) per term, when known).
#[inline]
pub(crate) fn add_grid<O: IndexMut<usize, Output = f64>>(
    terms: &[(usize, f64, f64, f64)],
    rotation: Option<&[(f64, f64)]>,
    t0: f64,
    delta: f64,
    out: &mut [O],
) {
    for (j, &(i, a, w, p)) in terms.iter().enumerate() {
        let (mut s, mut c) = math::sin_cos(w * t0 + p);
        let (sr, cr) = rotation.map_or_else(|| math::sin_cos(w * delta), |r| r[j]);
        for o in out.iter_mut() {
            o[i] += a * s;
            (s, c) = (s * cr + c * sr, c * cr - s * sr);
        }
    }
}

/// Runtime disturbance: every term flattened into (joint index, A, ω, φ).
#[derive(Clone, Debug, Default)]
pub struct Disturbance {
    terms: Vec<(usize, f64, f64, f64)>,
    /// (sin ωδ, cos ωδ) per term for the grid step δ = `grid_step` (see [`Disturbance::with_grid_step`]).
    rotation: Vec<(f64, f64)>,
    grid_step: Option<f64>,
}

impl Disturbance {
    pub fn new(cfg: &DisturbanceConfig, seed: u64) -> Self {
        let noise = cfg.noise.as_ref().map(|n| (&n.std[..], n.bandwidth_hz, n.tones));
        Self { terms: terms(cfg.scale, &cfg.sines, noise, seed), rotation: Vec::new(), grid_step: None }
    }

    /// Precompute each term's phasor rotation for grids of step `delta`, so that
    /// [`Disturbance::eval_grid`] with that step costs one `sin_cos` per term instead of two.
    /// The results are bit-for-bit the same.
    pub fn with_grid_step(mut self, delta: f64) -> Self {
        self.rotation = self.terms.iter().map(|&(_, _, w, _)| math::sin_cos(w * delta)).collect();
        self.grid_step = Some(delta);
        self
    }

    /// F_d at t0, t0 + δ, …, t0 + (n − 1)δ into `out` (n = `out.len()`), rotating each term's
    /// phasor by ωδ instead of evaluating a sine per instant: one `sin_cos` pair per term for
    /// the whole grid. Equal to [`Disturbance::eval`] up to a few ulps.
    #[inline]
    pub fn eval_grid(&self, t0: f64, delta: f64, out: &mut [[f64; 2]]) {
        out.iter_mut().for_each(|o| *o = [0.0; 2]);
        let cached = self.grid_step.is_some_and(|step| step.to_bits() == delta.to_bits());
        add_grid(&self.terms, cached.then_some(&self.rotation[..]), t0, delta, out);
    }

    /// F_d(t) (N·m).
    #[inline]
    pub fn eval(&self, t: f64) -> [f64; 2] {
        let mut d = [0.0; 2];
        for &(i, a, w, p) in &self.terms {
            d[i] += a * math::sin_cos(w * t + p).0;
        }
        d
    }
}

/// The disturbances of a batch on SIMD lanes: each joint's terms in their order, one column per
/// lane, padded with terms of zero amplitude (which add +0, changing no bit) to the longest
/// lane's count. [`DisturbanceLanes::eval_grid`] is [`Disturbance::eval_grid`] on every lane.
#[derive(Clone, Debug)]
pub(crate) struct DisturbanceLanes {
    joints: [Vec<TermLanes>; 2],
}

#[derive(Clone, Copy, Debug, Default)]
struct TermLanes {
    amplitude: Lanes,
    omega: Lanes,
    phase: Lanes,
    /// sin ωδ, cos ωδ for the grid step δ.
    rotation: (Lanes, Lanes),
}

impl DisturbanceLanes {
    /// Room for the terms per joint of every disturbance in `all`.
    pub(crate) fn new<'a>(all: impl Iterator<Item = &'a Disturbance>) -> Self {
        let mut most = [0; 2];
        for d in all {
            for (i, m) in most.iter_mut().enumerate() {
                *m = (*m).max(d.terms.iter().filter(|t| t.0 == i).count());
            }
        }
        Self { joints: most.map(|n| vec![TermLanes::default(); n]) }
    }

    /// Whether every disturbance of `all` has room here.
    pub(crate) fn fits<'a>(&self, mut all: impl Iterator<Item = &'a Disturbance>) -> bool {
        all.all(|d| (0..2).all(|i| d.terms.iter().filter(|t| t.0 == i).count() <= self.joints[i].len()))
    }

    /// Put `d` (built [`Disturbance::with_grid_step`]`(delta)`) into lane `l`.
    pub(crate) fn set(&mut self, l: usize, d: &Disturbance, delta: f64) {
        for (i, slots) in self.joints.iter_mut().enumerate() {
            let mut terms = d.terms.iter().enumerate().filter(|(_, t)| t.0 == i);
            for slot in slots.iter_mut() {
                let (a, w, p, (sr, cr)) = match terms.next() {
                    Some((j, &(_, a, w, p))) => {
                        let cached = d.grid_step.is_some_and(|s| s.to_bits() == delta.to_bits());
                        (a, w, p, if cached { d.rotation[j] } else { math::sin_cos(w * delta) })
                    }
                    None => (0.0, 0.0, 0.0, (0.0, 1.0)),
                };
                (slot.amplitude[l], slot.omega[l], slot.phase[l]) = (a, w, p);
                (slot.rotation.0[l], slot.rotation.1[l]) = (sr, cr);
            }
        }
    }

    /// F_d at t0 + jδ for every lane into `out[j]` (the δ of [`DisturbanceLanes::set`]).
    #[inline(always)]
    pub(crate) fn eval_grid<S: Simd>(&self, v: Vectors<S>, t0: &Lanes, out: &mut [[Lanes; 2]]) {
        out.iter_mut().for_each(|o| *o = [[0.0; LANES]; 2]);
        for (i, terms) in self.joints.iter().enumerate() {
            for term in terms {
                let mut x = [0.0; LANES];
                for l in 0..LANES {
                    x[l] = term.omega[l] * t0[l] + term.phase[l];
                }
                let (mut s, mut c) = math::sin_cos_lanes(&x);
                let (sr, cr) = term.rotation;
                for o in out.iter_mut() {
                    o[i] = v.add(&o[i], &v.mul(&term.amplitude, &s));
                    (s, c) = (v.add(&v.mul(&s, &cr), &v.mul(&c, &sr)), v.sub(&v.mul(&c, &cr), &v.mul(&s, &sr)));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rotated phasors give the same F_d as one sine per instant. At t ≈ 100 s the sine
    /// arguments ω t ~ 10⁴ rad carry rounding of ~1e-12 rad either way, hence 1e-11 N·m.
    #[test]
    fn grid_matches_pointwise_evaluation() {
        let mut cfg = DisturbanceConfig::paper();
        cfg.noise = Some(NoiseConfig { std: [0.1, 0.05], bandwidth_hz: 20.0, tones: 16 });
        let d = Disturbance::new(&cfg, 3);
        let mut grid = [[0.0; 2]; 9];
        for t0 in [0.0, 1.2345, 99.9995] {
            d.eval_grid(t0, 2.5e-4, &mut grid);
            let mut cached = [[0.0; 2]; 9];
            d.clone().with_grid_step(2.5e-4).eval_grid(t0, 2.5e-4, &mut cached);
            assert_eq!(grid, cached, "the cached rotation changes nothing");
            for (j, g) in grid.iter().enumerate() {
                let p = d.eval(t0 + 2.5e-4 * j as f64);
                assert!((g[0] - p[0]).abs() < 1e-11 && (g[1] - p[1]).abs() < 1e-11, "t0 = {t0}, j = {j}");
            }
        }
    }
}
