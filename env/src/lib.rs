//! # funnelbot-env
//!
//! A fast, exact closed-loop simulation of the 2-link Scorbot arm under the controllers of
//! Han & Lee (2015): the prescribed-performance controller (PCC) with symmetric and asymmetric
//! funnels, and the SMC and FSMC baselines, all decentralized with RBF networks and adaptive
//! robust terms. Pure library: no file or terminal I/O.
//!
//! ```
//! use funnelbot_env::{simulate, Config};
//!
//! // A preset is resolved and validated once; a change makes a new resolved config.
//! let cfg = Config::preset("paper-sim-pcc-k5")?.edit(|c| c.sim.duration = 1.0)?;
//! let run = simulate(&cfg)?;
//! assert!(run.metrics.breach.is_none());
//! # Ok::<(), funnelbot_env::Error>(())
//! ```
//!
//! Map of the crate (equation numbers are the paper's):
//! - [`plant`]: M, C, G, friction, payload, perturbation (1).
//! - [`actuator`]: ideal or DC motor with voltage saturation (50).
//! - [`sensor`]: exact or encoder.
//! - [`funnel`]: F(t), Ḟ(t), symmetric and asymmetric (8)-(13).
//! - [`rbf`]: Φ(X) (14)-(15).
//! - [`controller`]: PCC (18)-(31), SMC (43)-(44), FSMC (45)-(48), adaptive laws (23)-(24).
//! - [`reference`](mod@reference): sines, the task-space circle (53), point-to-point moves.
//! - [`math`]: the simulation's own exp, tanh and sin_cos (about 1 ulp; plain arithmetic a vector version can repeat bit for bit).
//! - [`sim`]: sampled and continuous rollouts; [`metrics`]: what they report, the margins in dense
//!   time (the private `dense`: a lower bound of the margin between the ticks).
//! - [`batch`]: many sampled rollouts in lockstep on SIMD lanes, bit for bit as one alone;
//!   [`lanes`]: its vocabulary (a leaf the physics modules build their lane mirrors from).
//! - [`step`]: an agent-period stepping API around the sampled rollout (the Gymnasium envs).
//! - [`uncertainty`]: the box of perturbations and how one point of it changes a config.
//! - [`config`]: the TOML schema, layering, and [`Resolved`], the one resolved and validated form
//!   the rollouts take; [`presets`]: the built-in configs (the files of `env/presets/`).

pub mod actuator;
pub mod arm;
pub mod batch;
pub mod chain;
mod check;
pub mod config;
pub mod controller;
mod dense;
pub mod disturbance;
mod error;
pub mod funnel;
pub mod lanes;
pub mod math;
pub mod metrics;
pub mod ode;
pub mod plant;
pub mod presets;
pub mod rbf;
pub mod reference;
pub mod sensor;
pub mod sim;
pub mod step;
pub mod uncertainty;

pub use batch::simulate_batch;
/// The most RK4 substeps per controller period (`sim.substeps`, and the arm loop's automatic ones).
pub use check::MAX_SUBSTEPS;
pub use config::{Config, ConfigText, Layers, Mode, Resolved};
pub use error::Error;
pub use metrics::{Breach, Divergence, FunnelKind, Metrics, Trajectory};
pub use sim::{Interval, Rollout, SampledSim, Status, simulate};
pub use uncertainty::{Deviation, Uncertainty};
