//! The robustness envelope: how far the stated box can be widened outward, one direction at a
//! time and all at once, before the falsifier finds a counterexample (docs/tuning.md, "The
//! robustness envelope").
//!
//! A widening w ≥ 0 of a direction scales how far its range reaches beyond the nominal point:
//! a factor range [lo, hi] becomes [lo/(1 + w), hi·(1 + w)] (friction ×2 → ×2(1 + w)), a range
//! that starts at zero (payload, encoder noise) reaches hi·(1 + w), the reference offset
//! ±0.1 rad becomes ±0.1(1 + w) rad, the initial error 0.05 rad becomes 0.05(1 + w) rad. w = 0
//! is the stated box. For each direction the search runs at w = 0 (once, shared), then at
//! widenings doubling from the smallest asked for up to the largest, until one breaches; then it
//! bisects between the widest clean and that one, with the same settings (budget, seed) at every
//! step, so an edge near the stated box is placed as finely, relative to its size, as a far
//! one. The edge it reports is where *this
//! search* first finds a counterexample: a finite search of a non-convex box, so the widest
//! clean widening is not a proof that nothing breaches there, and the bisection assumes that a
//! wider box breaches whenever a narrower one does (true of the boxes, which nest; a search
//! can still miss inside a wider box what it found inside a narrower one).

use serde::{Deserialize, Serialize};

use funnelbot_env::Uncertainty;

use super::{Evaluation, FalsifySettings, Subject, falsify};
use crate::error::TunerError;
use crate::evaluator::Evaluator;

/// A direction the box is widened in: one family of its dimensions (all joints), or all.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    Payload,
    FrictionScale,
    MassScale,
    InertiaScale,
    DisturbanceScale,
    EncoderNoise,
    InitialError,
    ReferenceAmplitudeScale,
    ReferenceOffset,
    ReferenceFrequencyScale,
    /// Every direction above at once, by the same w.
    Whole,
}

impl Direction {
    /// Every direction, the whole box last.
    pub const ALL: [Direction; 11] = [
        Direction::Payload,
        Direction::FrictionScale,
        Direction::MassScale,
        Direction::InertiaScale,
        Direction::DisturbanceScale,
        Direction::EncoderNoise,
        Direction::InitialError,
        Direction::ReferenceAmplitudeScale,
        Direction::ReferenceOffset,
        Direction::ReferenceFrequencyScale,
        Direction::Whole,
    ];

    /// The box key it widens (`whole` for all of them).
    pub fn name(self) -> &'static str {
        match self {
            Direction::Payload => "payload",
            Direction::FrictionScale => "friction_scale",
            Direction::MassScale => "mass_scale",
            Direction::InertiaScale => "inertia_scale",
            Direction::DisturbanceScale => "disturbance_scale",
            Direction::EncoderNoise => "encoder_noise",
            Direction::InitialError => "initial_error",
            Direction::ReferenceAmplitudeScale => "reference_amplitude_scale",
            Direction::ReferenceOffset => "reference_offset",
            Direction::ReferenceFrequencyScale => "reference_frequency_scale",
            Direction::Whole => "whole",
        }
    }

    /// The direction named `name` ([`Direction::name`]); the error lists the names.
    pub fn parse(name: &str) -> Result<Direction, TunerError> {
        Direction::ALL.into_iter().find(|d| d.name() == name).ok_or_else(|| {
            let known: Vec<&str> = Direction::ALL.iter().map(|d| d.name()).collect();
            TunerError::invalid("envelope direction", name, format!("one of {}", known.join(", ")))
        })
    }

    /// `box` widened outward by `w` ≥ 0 in this direction (module docs).
    pub fn widen(self, stated: &Uncertainty, w: f64) -> Uncertainty {
        let f = 1.0 + w;
        let factor = |r: [f64; 2]| [r[0] / f, r[1] * f];
        let upward = |r: [f64; 2]| [r[0], r[1] * f];
        let mut u = stated.clone();
        let one = |d: Direction, u: &mut Uncertainty| match d {
            Direction::Payload => u.payload = upward(stated.payload),
            Direction::FrictionScale => u.friction_scale = factor(stated.friction_scale),
            Direction::MassScale => u.mass_scale = factor(stated.mass_scale),
            Direction::InertiaScale => u.inertia_scale = factor(stated.inertia_scale),
            Direction::DisturbanceScale => u.disturbance_scale = factor(stated.disturbance_scale),
            Direction::EncoderNoise => u.encoder_noise = upward(stated.encoder_noise),
            Direction::InitialError => u.initial_error = stated.initial_error * f,
            Direction::ReferenceAmplitudeScale => {
                u.reference_amplitude_scale = factor(stated.reference_amplitude_scale);
            }
            Direction::ReferenceOffset => u.reference_offset = stated.reference_offset.map(|x| x * f),
            Direction::ReferenceFrequencyScale => {
                u.reference_frequency_scale = factor(stated.reference_frequency_scale);
            }
            Direction::Whole => {}
        };
        match self {
            Direction::Whole => Direction::ALL.iter().filter(|&&d| d != Direction::Whole).for_each(|&d| one(d, &mut u)),
            d => one(d, &mut u),
        }
        u
    }
}

/// Settings of an envelope. Every field has a default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvelopeSettings {
    /// The widest widening searched, in (0, 100]. Default 4 (ranges reaching 5× as far).
    pub max_widening: f64,
    /// The first widening searched after the stated box, in (0, max_widening]; the next ones
    /// double it. Default 0.01.
    pub smallest_widening: f64,
    /// Bisection steps between the widest clean and the narrowest failing widening (0 ..= 20):
    /// an edge at w is known to w / 2^bisections. Default 4.
    pub bisections: usize,
    /// The directions, in order (default [`Direction::ALL`]).
    pub directions: Vec<Direction>,
}

impl Default for EnvelopeSettings {
    fn default() -> Self {
        Self { max_widening: 4.0, smallest_widening: 0.01, bisections: 4, directions: Direction::ALL.to_vec() }
    }
}

impl EnvelopeSettings {
    /// Check every field; the error names `envelope.<field>`, the value and the allowed range.
    pub fn validate(&self) -> Result<(), TunerError> {
        if !(self.max_widening > 0.0 && self.max_widening <= 100.0) {
            return Err(TunerError::invalid(
                "envelope.max_widening",
                format!("{:e}", self.max_widening),
                "in (0, 100]",
            ));
        }
        if !(self.smallest_widening > 0.0 && self.smallest_widening <= self.max_widening) {
            return Err(TunerError::invalid(
                "envelope.smallest_widening",
                self.smallest_widening,
                format!("in (0, max_widening = {}]", self.max_widening),
            ));
        }
        if self.bisections > 20 {
            return Err(TunerError::invalid("envelope.bisections", self.bisections, "0..=20"));
        }
        // At most 20 doublings from the smallest widening to the widest: a search each.
        if self.smallest_widening < self.max_widening / f64::from(1 << 20) {
            return Err(TunerError::invalid(
                "envelope.smallest_widening",
                format!("{:e}", self.smallest_widening),
                format!(
                    "at least max_widening / 2^20 = {:e} (at most 20 doublings)",
                    self.max_widening / f64::from(1 << 20)
                ),
            ));
        }
        if self.directions.is_empty() {
            return Err(TunerError::invalid("envelope.directions", "[]", "at least one direction"));
        }
        if let Some((k, d)) = self.directions.iter().enumerate().find(|(k, d)| self.directions[..*k].contains(d)) {
            return Err(TunerError::invalid(
                format!("envelope.directions[{}]", k + 1),
                d.name(),
                "each direction once",
            ));
        }
        Ok(())
    }
}

/// One search of a widened box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Step<P, M> {
    pub widening: f64,
    pub evaluations: u64,
    /// The search's lowest robustness ρ (≤ 0 for a counterexample).
    pub worst_robustness: f64,
    /// The worst counterexample found, if any.
    pub counterexample: Option<Evaluation<P, M>>,
}

/// The envelope along one direction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Edge<P, M> {
    pub direction: Direction,
    /// Whether widening changes the box in this direction at all: not for a range that is the
    /// single point 0 (a payload of [0, 0], no encoder noise, no offset, no initial error), which
    /// is then not searched (`clean` and `breached` are about the stated box alone).
    pub widened: bool,
    /// The widest widening searched without a counterexample; `None` when the stated box itself
    /// has one.
    pub clean: Option<f64>,
    /// The narrowest widening with a counterexample; `None` when even the widest searched has
    /// none (the edge lies beyond `max_widening`).
    pub breached: Option<f64>,
    /// The box at `breached`, and its worst counterexample (the first found past the edge).
    pub breached_box: Option<Uncertainty>,
    pub first_counterexample: Option<Evaluation<P, M>>,
    /// Every search along this direction, by widening.
    pub steps: Vec<Step<P, M>>,
}

/// The result of [`envelope`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Envelope<P, M> {
    pub settings: EnvelopeSettings,
    pub falsify: FalsifySettings,
    /// Simulations in all.
    pub evaluations: u64,
    pub edges: Vec<Edge<P, M>>,
}

/// The envelope of `config` around `stated` (module docs): per direction of `settings`, the
/// widest widening the falsifier (`falsify_settings`, the same at every step) finds clean and
/// the narrowest it breaches. `progress(direction, searches done in all)` after every search.
pub fn envelope<S: Subject>(
    config: &S::Config,
    stated: &Uncertainty,
    falsify_settings: &FalsifySettings,
    settings: &EnvelopeSettings,
    evaluator: &dyn Evaluator,
    progress: &mut dyn FnMut(Direction, usize),
) -> Result<Envelope<S::Point, S::Metrics>, TunerError> {
    settings.validate()?;
    falsify_settings.validate()?;
    stated.validate("uncertainty")?;
    let mut searches = 0;
    let mut evaluations = 0;
    let mut search = |d: Direction, w: f64| -> Result<Step<S::Point, S::Metrics>, TunerError> {
        let f = falsify::<S>(config, &d.widen(stated, w), falsify_settings, evaluator, &mut |_| {})?;
        searches += 1;
        evaluations += f.evaluations;
        progress(d, searches);
        Ok(Step {
            widening: w,
            evaluations: f.evaluations,
            worst_robustness: f.worst.robustness,
            counterexample: f.counterexamples.into_iter().next(),
        })
    };
    // The stated box is the same in every direction: searched once.
    let start = search(settings.directions[0], 0.0)?;
    let mut edges = Vec::with_capacity(settings.directions.len());
    for &d in &settings.directions {
        let mut steps = vec![start.clone()];
        let widened = d.widen(stated, settings.max_widening) != *stated;
        if start.counterexample.is_none() && widened {
            // Doubling until a breach (or the widest), then bisecting the last bracket.
            let (mut lo, mut w) = (0.0, settings.smallest_widening);
            let breached = loop {
                let step = search(d, w)?;
                let fails = step.counterexample.is_some();
                steps.push(step);
                if fails {
                    break Some(w);
                }
                lo = w;
                if w >= settings.max_widening {
                    break None;
                }
                w = (2.0 * w).min(settings.max_widening);
            };
            if let Some(mut hi) = breached {
                for _ in 0..settings.bisections {
                    let mid = 0.5 * (lo + hi);
                    let step = search(d, mid)?;
                    if step.counterexample.is_some() {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                    steps.push(step);
                }
            }
        }
        steps.sort_by(|a, b| a.widening.total_cmp(&b.widening));
        let clean = steps.iter().filter(|s| s.counterexample.is_none()).map(|s| s.widening).reduce(f64::max);
        let first = steps.iter().find(|s| s.counterexample.is_some());
        edges.push(Edge {
            direction: d,
            widened,
            clean,
            breached: first.map(|s| s.widening),
            breached_box: first.map(|s| d.widen(stated, s.widening)),
            first_counterexample: first.and_then(|s| s.counterexample.clone()),
            steps,
        });
    }
    Ok(Envelope { settings: settings.clone(), falsify: falsify_settings.clone(), evaluations, edges })
}

#[cfg(test)]
// The widened ranges compared are exact: products by 1 + w of exactly representable numbers the
// widening code computes the same way.
#[allow(clippy::float_cmp)]
mod tests {
    use funnelbot_env::uncertainty::Dimension;
    use funnelbot_env::{Breach, Error as EnvError, FunnelKind};

    use super::*;
    use crate::evaluator::Local;
    use crate::falsify::Outcome;

    /// A subject with a planted edge: an arm whose only weakness is the payload, breaching at
    /// `payload ≥ edge` kg (its config is the edge), with margin 1 − payload / edge.
    struct Planted;

    impl Subject for Planted {
        type Config = f64;
        type Point = f64;
        type Metrics = f64;
        const JOB: &'static str = "planted";

        fn dimensions(_: &f64, u: &Uncertainty) -> Result<Vec<Dimension>, TunerError> {
            Ok(u.dimensions_for(1))
        }

        fn point(c: &f64, u: &Uncertainty, x: &[f64]) -> Result<f64, TunerError> {
            let dims = Self::dimensions(c, u)?;
            // A box whose payload range is one point has no payload dimension: that payload.
            Ok(match dims.iter().position(|d| d.name == "payload") {
                Some(k) => dims[k].lo + (dims[k].hi - dims[k].lo) * x[k],
                None => u.payload[0],
            })
        }

        fn unchanged(_: &f64) -> Result<f64, TunerError> {
            Ok(0.0)
        }

        fn apply(edge: &f64, payload: &f64) -> Result<f64, EnvError> {
            Ok(1.0 - payload / edge)
        }

        fn evaluation_config(edge: &f64, payload: &f64) -> Result<f64, TunerError> {
            Ok(Self::apply(edge, payload)?)
        }

        fn check(_: &f64) -> Result<(), TunerError> {
            Ok(())
        }

        /// The "config" of a point is its margin already.
        fn simulate(margins: Vec<f64>) -> Vec<Result<f64, EnvError>> {
            margins.into_iter().map(Ok).collect()
        }

        fn outcome(m: &f64) -> Outcome {
            let breach = (*m <= 0.0).then_some(Breach {
                t: 1.0,
                joint: 1,
                error: 1.0,
                bound: 1.0,
                funnel: FunnelKind::Spec,
                between_samples: false,
            });
            Outcome { min_margin: *m, sampled_margin: *m, diverged: false, breach, joint_limit: false }
        }

        fn is_finite(m: &f64) -> bool {
            m.is_finite()
        }
    }

    fn run(edge: f64, settings: &EnvelopeSettings) -> Envelope<f64, f64> {
        let falsify = FalsifySettings { budget: 60, ..FalsifySettings::default() };
        envelope::<Planted>(&edge, &Uncertainty::default(), &falsify, settings, &Local, &mut |_, _| {}).unwrap()
    }

    #[test]
    fn the_bisection_finds_a_planted_edge_and_only_along_its_direction() {
        // The default box reaches 1 kg; an edge at 1.7 kg is a widening of 0.7.
        let settings = EnvelopeSettings::default();
        let env = run(1.7, &settings);
        let bisected = 2f64.powi(settings.bisections as i32);
        for edge in &env.edges {
            match edge.direction {
                Direction::Payload | Direction::Whole => {
                    let (clean, breached) = (edge.clean.unwrap(), edge.breached.unwrap());
                    assert!(clean < 0.7 && 0.7 <= breached && breached - clean <= breached / bisected, "{edge:?}");
                    let cx = edge.first_counterexample.as_ref().unwrap();
                    assert!(cx.deviation >= 1.7 && cx.robustness <= 0.0, "{cx:?}");
                    assert_eq!(edge.breached_box.as_ref().unwrap().payload[1], 1.0 + breached);
                    // 0; 0.01, 0.02, …, 0.64 clean and 1.28 breached; then the bisections.
                    assert_eq!(edge.steps.len(), 1 + 8 + settings.bisections);
                }
                // The other directions do not move the payload: clean to the widest (0; 0.01
                // doubling to 2.56; 4).
                _ => {
                    assert_eq!((edge.clean, edge.breached), (Some(settings.max_widening), None), "{edge:?}");
                    assert_eq!(edge.steps.len(), 1 + 10);
                }
            }
        }
        assert_eq!(env.edges.len(), Direction::ALL.len());
        // One shared search of the stated box (every edge's first step), then each edge's own.
        let own: u64 = env.edges.iter().flat_map(|e| &e.steps[1..]).map(|s| s.evaluations).sum();
        assert_eq!(env.evaluations, env.edges[0].steps[0].evaluations + own);
        let searches = 1 + env.edges.iter().map(|e| e.steps.len() - 1).sum::<usize>();
        assert_eq!(searches, 1 + 9 * 10 + 2 * (8 + settings.bisections));
        assert!(env.edges.iter().flat_map(|e| &e.steps).all(|s| (1..=60).contains(&s.evaluations)));
    }

    #[test]
    fn an_edge_inside_the_stated_box_or_beyond_the_widest_is_said_so() {
        let only = EnvelopeSettings { directions: vec![Direction::Payload], ..EnvelopeSettings::default() };
        let inside = &run(0.5, &only).edges[0];
        assert_eq!((inside.clean, inside.breached), (None, Some(0.0)), "{inside:?}");
        // Just past the stated box: placed finely (0.01 breaches; 4 bisections of [0, 0.01]).
        let near = &run(1.004, &only).edges[0];
        let (clean, breached) = (near.clean.unwrap(), near.breached.unwrap());
        assert!(clean < 0.004 && 0.004 <= breached && breached - clean <= 0.01 / 16.0 + 1e-15, "{near:?}");
        let beyond = &run(50.0, &only).edges[0];
        assert_eq!((beyond.clean, beyond.breached), (Some(4.0), None), "{beyond:?}");
    }

    #[test]
    fn widening_scales_each_range_outward_and_zero_is_the_stated_box() {
        let stated = Uncertainty::default();
        for d in Direction::ALL {
            assert_eq!(d.widen(&stated, 0.0), stated, "{d:?}");
            assert_eq!(Direction::parse(d.name()).unwrap(), d);
        }
        let w = Direction::FrictionScale.widen(&stated, 1.0);
        assert_eq!((w.friction_scale, w.payload), ([0.25, 4.0], stated.payload));
        let all = Direction::Whole.widen(&stated, 1.0);
        assert_eq!(all.payload, [0.0, 2.0]);
        assert_eq!(all.reference_offset, [-0.2, 0.2]);
        assert_eq!(all.initial_error, 0.1);
        assert!(all.validate("u").is_ok());
        let e = Direction::parse("payloads").unwrap_err().to_string();
        assert!(e.contains("payloads") && e.contains("friction_scale"), "{e}");
        let bad = EnvelopeSettings { max_widening: 0.0, ..EnvelopeSettings::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("envelope.max_widening"));
        let twice = EnvelopeSettings {
            directions: vec![Direction::Payload, Direction::Payload],
            ..EnvelopeSettings::default()
        };
        let e = twice.validate().unwrap_err().to_string();
        assert!(e.contains("envelope.directions[2]") && e.contains("payload") && e.contains("once"), "{e}");
        let tiny = EnvelopeSettings { smallest_widening: 1e-300, ..EnvelopeSettings::default() };
        assert!(tiny.validate().unwrap_err().to_string().contains("2^20"));
    }

    #[test]
    fn a_range_that_is_the_point_zero_is_not_widened_nor_searched() {
        let stated = Uncertainty { payload: [0.0, 0.0], ..Uncertainty::default() };
        let only = EnvelopeSettings {
            directions: vec![Direction::Payload, Direction::MassScale],
            ..EnvelopeSettings::default()
        };
        let falsify = FalsifySettings { budget: 60, ..FalsifySettings::default() };
        let env = envelope::<Planted>(&1.7, &stated, &falsify, &only, &Local, &mut |_, _| {}).unwrap();
        let (payload, mass) = (&env.edges[0], &env.edges[1]);
        // The payload is not widened (a [0, 0] range stays [0, 0]): only the stated box searched.
        assert!(!payload.widened && payload.steps.len() == 1, "{payload:?}");
        assert_eq!((payload.clean, payload.breached), (Some(0.0), None));
        // The mass range widens (and, with no payload, never breaches the planted subject).
        assert!(mass.widened && mass.clean == Some(only.max_widening) && mass.breached.is_none(), "{mass:?}");
    }
}
