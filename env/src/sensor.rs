//! Sensors: what the controllers see. Exact, or an incremental encoder with quantisation
//! q_m = round((q + n)/Δ)·Δ (n optional seeded Gaussian noise) and velocity from a first-order
//! low-pass-filtered backward difference, v_k = v_{k−1} + α ((q_m,k − q_m,k−1)/T_s − v_{k−1}),
//! α = 1 − exp(−2π f_c T_s).
//!
//! [`DEFAULT_ENCODER`] is the one built-in encoder: the uncertainty box's default and what an
//! exact sensor becomes when an episode asks for encoder noise.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::check;
use crate::error::Error;

/// `[sensor]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SensorConfig {
    Exact,
    Encoder {
        /// Quantisation step Δ (rad/count); Scorbot: (π/2)/10216.
        resolution: f64,
        /// Cut-off f_c of the velocity filter (Hz).
        velocity_cutoff_hz: f64,
        /// Standard deviation of Gaussian position noise before quantisation (rad); 0 for none.
        #[serde(default)]
        noise_std: f64,
    },
}

impl SensorConfig {
    pub(crate) fn validate(&self, path: &str) -> Result<(), Error> {
        if let SensorConfig::Encoder { resolution, velocity_cutoff_hz, noise_std } = self {
            check::positive(format_args!("{path}.resolution"), *resolution)?;
            check::positive(format_args!("{path}.velocity_cutoff_hz"), *velocity_cutoff_hz)?;
            check::non_negative(format_args!("{path}.noise_std"), *noise_std)?;
        }
        Ok(())
    }
}

/// An encoder's fixed properties; the noise std is chosen per scenario ([`EncoderModel::with_noise`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncoderModel {
    /// Quantisation step Δ (rad/count).
    pub resolution: f64,
    /// Cut-off f_c of the velocity filter (Hz).
    pub velocity_cutoff_hz: f64,
}

impl EncoderModel {
    /// The sensor config of this encoder with Gaussian position noise `noise_std` (rad).
    pub const fn with_noise(self, noise_std: f64) -> SensorConfig {
        SensorConfig::Encoder { resolution: self.resolution, velocity_cutoff_hz: self.velocity_cutoff_hz, noise_std }
    }
}

/// The Scorbot's encoder: (π/2)/10216 = 1.5376e-4 rad/count, rounded to 1.54e-4 as the tuning
/// problem has always used it (so tuned results stay bit-identical), and a 200 Hz velocity
/// filter (α ≈ 0.72 at 1 kHz).
pub const DEFAULT_ENCODER: EncoderModel = EncoderModel { resolution: 1.54e-4, velocity_cutoff_hz: 200.0 };

/// Measured position and velocity of both joints.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Measurement {
    pub q: [f64; 2],
    pub dq: [f64; 2],
}

/// An encoder's constants and its noise stream, one per rollout, shared by every joint: the one
/// model of the 2-link [`Sensor`] and the n-joint arm loop's sensor.
#[derive(Clone, Debug)]
pub struct Encoder {
    res: f64,
    alpha: f64,
    dt: f64,
    noise: Option<Normal<f64>>,
    rng: ChaCha8Rng,
}

impl Encoder {
    pub(crate) fn new(resolution: f64, velocity_cutoff_hz: f64, noise_std: f64, sample_period: f64, seed: u64) -> Self {
        Self {
            res: resolution,
            alpha: 1.0 - (-2.0 * std::f64::consts::PI * velocity_cutoff_hz * sample_period).exp(),
            dt: sample_period,
            noise: (noise_std > 0.0).then(|| Normal::new(0.0, noise_std).expect("validated std")),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5e45_0e00),
        }
    }

    /// The quantised reading round((q + n)/Δ)·Δ of one joint (one noise draw, joints in order).
    #[inline]
    pub(crate) fn quantise(&mut self, q: f64) -> f64 {
        let n = self.noise.as_ref().map_or(0.0, |d| d.sample(&mut self.rng));
        ((q + n) / self.res).round() * self.res
    }

    /// The filtered velocity v_k = v_{k−1} + α ((q_m,k − q_m,k−1)/T_s − v_{k−1}) of one joint.
    #[inline]
    pub(crate) fn velocity(&self, qm: f64, prev_qm: f64, prev_v: f64) -> f64 {
        let raw = (qm - prev_qm) / self.dt;
        prev_v + self.alpha * (raw - prev_v)
    }
}

/// Runtime sensor with its filter state.
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)] // one per rollout; boxing would add an indirection per tick
pub enum Sensor {
    Exact,
    Encoder { encoder: Encoder, last: Option<Measurement> },
}

impl Sensor {
    /// `sample_period` is the controller period T_s; `seed` seeds the noise.
    pub fn new(cfg: &SensorConfig, sample_period: f64, seed: u64) -> Self {
        match *cfg {
            SensorConfig::Exact => Sensor::Exact,
            SensorConfig::Encoder { resolution, velocity_cutoff_hz, noise_std } => Sensor::Encoder {
                encoder: Encoder::new(resolution, velocity_cutoff_hz, noise_std, sample_period, seed),
                last: None,
            },
        }
    }

    /// Sample the sensor at one controller tick.
    #[inline]
    pub fn measure(&mut self, q: [f64; 2], dq: [f64; 2]) -> Measurement {
        match self {
            Sensor::Exact => Measurement { q, dq },
            Sensor::Encoder { encoder, last } => {
                let qm = [encoder.quantise(q[0]), encoder.quantise(q[1])];
                let m = match last {
                    // The first sample starts the filter at the true (initial) velocity.
                    None => Measurement { q: qm, dq },
                    Some(prev) => {
                        Measurement { q: qm, dq: [0, 1].map(|i| encoder.velocity(qm[i], prev.q[i], prev.dq[i])) }
                    }
                };
                *last = Some(m);
                m
            }
        }
    }
}
