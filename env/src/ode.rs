//! Adaptive Dormand–Prince 5(4) with FSAL, error-per-step control and the method's own
//! continuous extension as dense output.
//!
//! Written here rather than taken from a crate because the closed loop needs three things the
//! Rust ODE crates do not combine: a right-hand side that can *refuse* a state (PCC is undefined
//! outside its funnel, so a stage that leaves it rejects the step and the step shrinks until the
//! crossing is bracketed to `min_step`), allocation-free stepping over a runtime-sized state
//! (the adaptive weights), and access to the stage derivatives for the dense output used to log
//! and locate events.
//!
//! Coefficients: Dormand & Prince (1980), as tabulated in Hairer, Nørsett & Wanner, *Solving
//! ODEs I*, Table 5.2. Error norm: RMS of e_i / (atol + rtol·max(|y_i|, |y_new,i|)); step factor
//! 0.9·err^{−1/5} clamped to [0.2, 5]. Dense output: the method's fourth-order continuous extension.

const C: [f64; 7] = [0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
const A: [[f64; 6]; 7] = [
    [0.0; 6],
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0.0, 0.0],
    [9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0.0],
    [35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0],
];
/// Dense-output coefficients of Dormand–Prince (Hairer's `dopri5`, continuous output of order 4).
const D: [f64; 7] = [
    -12715105075.0 / 11282082432.0,
    0.0,
    87487479700.0 / 32700410799.0,
    -10690763975.0 / 1880347072.0,
    701980252875.0 / 199316789632.0,
    -1453857185.0 / 822651844.0,
    69997945.0 / 29380423.0,
];
/// b − b̂ (fifth minus fourth order weights).
const E: [f64; 7] =
    [71.0 / 57600.0, 0.0, -71.0 / 16695.0, 71.0 / 1920.0, -17253.0 / 339200.0, 22.0 / 525.0, -1.0 / 40.0];

/// Why a step could not be taken.
#[derive(Clone, Debug, PartialEq)]
pub enum StepFailure<E> {
    /// The right-hand side refused the current state itself.
    AtStart(E),
    /// The step shrank below `min_step`; `last` is the last refusal by the right-hand side, if
    /// that is what shrank it.
    TooSmall { h: f64, last: Option<(f64, E)> },
}

/// Integrator state and preallocated work space.
#[derive(Clone, Debug)]
pub struct Dopri5 {
    k: [Vec<f64>; 7],
    y0: Vec<f64>,
    stage: Vec<f64>,
    rtol: f64,
    atol: f64,
    max_step: f64,
    min_step: f64,
    h: f64,
    fsal: bool,
    /// Accepted and rejected step counts.
    pub accepted: u64,
    pub rejected: u64,
}

impl Dopri5 {
    pub fn new(n: usize, rtol: f64, atol: f64, max_step: f64, min_step: f64) -> Self {
        Self {
            k: std::array::from_fn(|_| vec![0.0; n]),
            y0: vec![0.0; n],
            stage: vec![0.0; n],
            rtol,
            atol,
            max_step,
            min_step,
            h: (1e-5f64).min(max_step),
            fsal: false,
            accepted: 0,
            rejected: 0,
        }
    }

    /// Forget the stored derivative (call after changing y from outside).
    pub fn invalidate(&mut self) {
        self.fsal = false;
    }

    /// Take one accepted step from (t, y) of at most `t_end − t`; y is updated in place and the
    /// step length returned. `f(t, y, dy)` may refuse a state with `Err`.
    pub fn step<Er, F>(&mut self, t: f64, y: &mut [f64], t_end: f64, mut f: F) -> Result<f64, StepFailure<Er>>
    where
        F: FnMut(f64, &[f64], &mut [f64]) -> Result<(), Er>,
    {
        if !self.fsal {
            f(t, y, &mut self.k[0]).map_err(StepFailure::AtStart)?;
            self.fsal = true;
        }
        self.y0.copy_from_slice(y);
        let mut last = None;
        loop {
            let remaining = t_end - t;
            let mut h = self.h.min(self.max_step);
            let clipped = h >= remaining;
            if clipped {
                h = remaining;
            }
            if h < self.min_step && !clipped {
                return Err(StepFailure::TooSmall { h, last });
            }
            match self.attempt(t, h, y, &mut f) {
                Ok(err) if err <= 1.0 => {
                    let factor = if err > 0.0 { (0.9 * err.powf(-0.2)).clamp(0.2, 5.0) } else { 5.0 };
                    if !clipped || factor < 1.0 {
                        self.h = h * factor;
                    }
                    self.k.swap(0, 6);
                    self.accepted += 1;
                    return Ok(h);
                }
                Ok(err) => {
                    self.rejected += 1;
                    self.h = h * (0.9 * err.powf(-0.2)).clamp(0.2, 1.0);
                    y.copy_from_slice(&self.y0);
                }
                Err(e) => {
                    self.rejected += 1;
                    last = Some((t + h, e));
                    self.h = h * 0.25;
                    y.copy_from_slice(&self.y0);
                }
            }
            if !self.h.is_finite() || h <= 0.0 {
                return Err(StepFailure::TooSmall { h, last });
            }
        }
    }

    /// One trial step; writes y_new into y and returns the scaled error norm.
    fn attempt<Er, F>(&mut self, t: f64, h: f64, y: &mut [f64], f: &mut F) -> Result<f64, Er>
    where
        F: FnMut(f64, &[f64], &mut [f64]) -> Result<(), Er>,
    {
        let n = y.len();
        for s in 1..7 {
            for i in 0..n {
                let mut acc = 0.0;
                for (j, a) in A[s][..s].iter().enumerate() {
                    acc += a * self.k[j][i];
                }
                self.stage[i] = self.y0[i] + h * acc;
            }
            f(t + C[s] * h, &self.stage, &mut self.k[s])?;
        }
        // The seventh stage is evaluated at y_new itself (FSAL): y_new = stage 7's input.
        y.copy_from_slice(&self.stage);
        let mut sum = 0.0;
        for i in 0..n {
            let mut e = 0.0;
            for (j, ej) in E.iter().enumerate() {
                e += ej * self.k[j][i];
            }
            let scale = self.atol + self.rtol * self.y0[i].abs().max(y[i].abs());
            let r = h * e / scale;
            sum += r * r;
        }
        let err = (sum / n as f64).sqrt();
        Ok(if err.is_finite() { err } else { f64::INFINITY })
    }

    /// Dormand–Prince's own fourth-order continuous extension inside the last accepted step
    /// [t0, t0 + h] at θ ∈ [0, 1] (Hairer, Nørsett & Wanner II.6, the `contd5` of `dopri5`).
    pub fn dense(&self, theta: f64, h: f64, y1: &[f64], out: &mut [f64]) {
        let t1 = 1.0 - theta;
        // After the FSAL swap in `step`, k[6] holds stage 1 and k[0] stage 7; k[1..6] are intact.
        let stage = |j: usize| {
            if j == 0 {
                &self.k[6]
            } else if j == 6 {
                &self.k[0]
            } else {
                &self.k[j]
            }
        };
        for i in 0..out.len() {
            let (y0, k1, k7) = (self.y0[i], stage(0)[i], stage(6)[i]);
            let r2 = y1[i] - y0;
            let r3 = h * k1 - r2;
            let r4 = r2 - h * k7 - r3;
            let r5 = h * (0..7).map(|j| D[j] * stage(j)[i]).sum::<f64>();
            out[i] = y0 + theta * (r2 + t1 * (r3 + theta * (r4 + t1 * r5)));
        }
    }

    /// The state at the start of the last accepted step.
    pub fn previous(&self) -> &[f64] {
        &self.y0
    }
}
