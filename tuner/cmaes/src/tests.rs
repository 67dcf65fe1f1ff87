//! The solver on problems with known answers: sphere, ellipsoid and Rosenbrock against pycma's
//! evaluation counts, a half-space constraint in both ranking modes, never-feasible and
//! diverging problems, IPOP, the budget, determinism across thread counts and resume.

use super::bounds::Bounds;
use super::*;
use argmin::core::Executor;
use std::sync::Mutex;

/// Unconstrained test functions; `shift` moves the optimum.
#[derive(Clone, Copy)]
enum Func {
    Sphere,
    Ellipsoid,
    Rosenbrock,
}

struct Plain {
    func: Func,
    center: Vec<f64>,
}

impl Plain {
    fn new(func: Func, n: usize) -> Self {
        Plain { func, center: vec![0.0; n] }
    }

    fn value(&self, x: &[f64]) -> f64 {
        let n = x.len();
        let y: Vec<f64> = x.iter().zip(&self.center).map(|(a, c)| a - c).collect();
        match self.func {
            Func::Sphere => y.iter().map(|v| v * v).sum(),
            Func::Ellipsoid => {
                y.iter().enumerate().map(|(i, v)| 1e6_f64.powf(i as f64 / (n as f64 - 1.0)) * v * v).sum()
            }
            Func::Rosenbrock => {
                (0..n - 1).map(|i| 100.0 * (y[i + 1] - y[i] * y[i]).powi(2) + (1.0 - y[i]).powi(2)).sum()
            }
        }
    }
}

impl CostFunction for Plain {
    type Param = Vec<f64>;
    type Output = Fitness;

    fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
        Ok(Fitness::feasible(self.value(x)))
    }
}

/// Records every evaluated point.
struct Recorder<P> {
    inner: P,
    seen: Mutex<Vec<Vec<f64>>>,
}

impl<P: CostFunction<Param = Vec<f64>, Output = Fitness>> CostFunction for Recorder<P> {
    type Param = Vec<f64>;
    type Output = Fitness;

    fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
        self.seen.lock().unwrap().push(x.clone());
        self.inner.cost(x)
    }
}

/// min ‖x‖² s.t. x₀ ≥ 1: g = 1 − x₀, violation = max(0, g); optimum (1, 0, …, 0).
struct HalfSpace;

impl CostFunction for HalfSpace {
    type Param = Vec<f64>;
    type Output = Fitness;

    fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
        let f = x.iter().map(|v| v * v).sum();
        Ok(Fitness::with_constraint(f, 1.0 - x[0]))
    }
}

/// Never feasible: violation = 1 + ‖x − c‖²; diverges (NaN) for x₀ > 4.
struct NeverFeasible;

impl CostFunction for NeverFeasible {
    type Param = Vec<f64>;
    type Output = Fitness;

    fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
        if x[0] > 4.0 {
            return Ok(Fitness::new(f64::NAN, f64::NAN, f64::NAN));
        }
        let d: f64 = x.iter().map(|v| (v - 0.5) * (v - 0.5)).sum();
        Ok(Fitness::new(x[1], 1.0 + d, 1.0 + d))
    }
}

/// A solver in the box [-5, 5]ⁿ starting at (x0, …, x0).
fn boxed(n: usize, x0: f64, settings: Settings) -> CmaEs {
    CmaEs::new(vec![x0; n], Some(Bounds::new(vec![-5.0; n], vec![5.0; n]).unwrap()), settings).unwrap()
}

fn run<P>(problem: P, solver: CmaEs) -> (CmaEs, CmaesState)
where
    P: CostFunction<Param = Vec<f64>, Output = Fitness> + Sync,
{
    let res = Executor::new(problem, solver).run().unwrap();
    (res.solver, res.state)
}

/// Runs `func` in n dimensions to f < 1e-8 and returns the evaluations used.
fn converge(func: Func, n: usize, x0: f64, budget: u64, seed: u64) -> u64 {
    let solver =
        boxed(n, x0, Settings { seed, target: Some(0.99e-8), max_evaluations: Some(budget), ..Settings::default() });
    let (s, state) = run(Plain::new(func, n), solver);
    let (x, f) = s.best_feasible().unwrap();
    assert!(f < 1e-8, "n = {n}: f = {f:e} after {} evaluations, stop {:?}", s.evaluations(), s.stop_reason());
    assert_eq!(s.stop_reason(), Some(Stop::Target));
    assert_eq!(state.best_cost.to_bits(), f.to_bits());
    assert_eq!(state.best_individual.as_deref(), Some(x));
    s.evaluations()
}

// Budgets: 2 × pycma 4.5.0's median evaluations to f < 1e-8 (20 seeds, same x0, σ0 = 2.5,
// box [-5, 5]ⁿ): sphere 240 / 716 / 1515, ellipsoid 465 / 1484 / 4050,
// Rosenbrock 492 / 1740 / 5170 for n = 2 / 5 / 10.
#[test]
fn sphere_converges_within_pycma_budgets() {
    for (n, budget) in [(2, 480), (5, 1432), (10, 3030)] {
        let e = converge(Func::Sphere, n, 3.0, budget, 1);
        eprintln!("sphere n={n}: {e} evaluations");
    }
}

#[test]
fn ellipsoid_converges_within_pycma_budgets() {
    for (n, budget) in [(2, 930), (5, 2968), (10, 8100)] {
        let e = converge(Func::Ellipsoid, n, 3.0, budget, 1);
        eprintln!("ellipsoid n={n}: {e} evaluations");
    }
}

#[test]
fn rosenbrock_converges_within_pycma_budgets() {
    for (n, budget) in [(2, 984), (5, 3480), (10, 10340)] {
        let e = converge(Func::Rosenbrock, n, 0.0, budget, 2);
        eprintln!("rosenbrock n={n}: {e} evaluations");
    }
}

/// Evaluation counts over 20 seeds (release: `cargo test --release -p funnelbot-tuner --lib
/// survey -- --ignored --nocapture`), to compare with pycma's figures above.
#[test]
#[ignore = "survey, slow in debug"]
fn survey_evaluation_counts() {
    for (func, name, x0) in
        [(Func::Sphere, "sphere", 3.0), (Func::Ellipsoid, "ellipsoid", 3.0), (Func::Rosenbrock, "rosenbrock", 0.0)]
    {
        for n in [2, 5, 10] {
            let mut evals = Vec::new();
            let mut fails = 0;
            for seed in 1..=20 {
                let settings =
                    Settings { seed, target: Some(0.99e-8), max_evaluations: Some(100_000), ..Settings::default() };
                let solver = boxed(n, x0, settings);
                let (s, _) = run(Plain::new(func, n), solver);
                if s.stop_reason() == Some(Stop::Target) {
                    evals.push(s.evaluations());
                } else {
                    fails += 1;
                }
            }
            evals.sort_unstable();
            eprintln!(
                "{name} n={n}: median {} min {} max {} fails {fails}",
                evals[evals.len() / 2],
                evals[0],
                evals[evals.len() - 1]
            );
        }
    }
}

#[test]
fn unbounded_sphere_converges() {
    let settings = Settings { sigma0: 1.0, target: Some(1e-10), ..Settings::default() };
    let solver = CmaEs::new(vec![3.0; 5], None, settings).unwrap();
    let (s, _) = run(Plain::new(Func::Sphere, 5), solver);
    assert_eq!(s.stop_reason(), Some(Stop::Target));
    assert!(s.evaluations() < 1500, "{}", s.evaluations());
}

#[test]
fn candidates_stay_in_box_and_boundary_optimum_is_found() {
    let n = 4;
    let mut inner = Plain::new(Func::Sphere, n);
    inner.center = vec![7.0, 0.0, -6.0, 1.0]; // optimum of the box: (5, 0, -5, 1)
    let rec = Recorder { inner, seen: Mutex::new(Vec::new()) };
    let settings = Settings { sigma0: 4.0, max_evaluations: Some(4000), ..Settings::default() };
    let solver = CmaEs::new(vec![0.5; n], Some(Bounds::new(vec![-5.0; n], vec![5.0; n]).unwrap()), settings).unwrap();
    let res = Executor::new(rec, solver).run().unwrap();
    let seen = res.problem.problem.as_ref().unwrap().seen.lock().unwrap();
    assert_eq!(seen.len() as u64, res.solver.evaluations());
    assert!(seen.iter().flatten().all(|v| (-5.0..=5.0).contains(v)));
    let (x, _) = res.solver.best_feasible().unwrap();
    let want = [5.0, 0.0, -5.0, 1.0];
    for (a, b) in x.iter().zip(want) {
        assert!((a - b).abs() < 1e-6, "best {x:?}, want {want:?}");
    }
}

#[test]
fn same_seed_same_result_for_any_thread_count() {
    let go = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let settings = Settings {
                seed: 7,
                population_size: Some(16),
                ranking: Ranking::AugmentedLagrangian,
                ipop_restarts: 1,
                max_evaluations: Some(3000),
                ..Settings::default()
            };
            let solver = boxed(6, 2.0, settings);
            run(HalfSpace, solver).0
        })
    };
    let (a, b) = (go(1), go(2));
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
    let (xa, fa) = a.best_feasible().unwrap();
    let (xb, fb) = b.best_feasible().unwrap();
    assert_eq!(fa.to_bits(), fb.to_bits());
    assert!(xa.iter().zip(xb).all(|(p, q)| p.to_bits() == q.to_bits()));
    assert_eq!(a.history(), b.history());
}

fn check_halfspace(ranking: Ranking, x0: f64) {
    let n = 4;
    let solver = boxed(n, x0, Settings { ranking, seed: 3, max_evaluations: Some(6000), ..Settings::default() });
    let (s, state) = run(HalfSpace, solver);
    let (x, f) = s.best_feasible().unwrap();
    assert!(x[0] >= 1.0, "{ranking:?}: best {x:?} infeasible");
    assert!((f - 1.0).abs() < 1e-6, "{ranking:?}: f = {f}, x = {x:?}");
    assert!((x[0] - 1.0).abs() < 1e-6);
    assert!(x[1..].iter().all(|v| v.abs() < 1e-3), "{x:?}");
    assert_eq!(state.best_cost.to_bits(), f.to_bits());
    let (_, lv) = s.least_violating().unwrap();
    assert!(lv.is_feasible());
    let last = s.history().last().unwrap();
    eprintln!(
        "{ranking:?} from {x0}: f - 1 = {:e} after {} evaluations, stop {:?}, lambda_AL {:?}",
        f - 1.0,
        s.evaluations(),
        s.stop_reason(),
        last.al_multiplier
    );
}

#[test]
fn constrained_deb_converges_to_boundary() {
    check_halfspace(Ranking::Deb, 3.0);
    check_halfspace(Ranking::Deb, -3.0);
}

#[test]
fn constrained_al_converges_to_boundary() {
    check_halfspace(Ranking::AugmentedLagrangian, 3.0);
    check_halfspace(Ranking::AugmentedLagrangian, -3.0);
}

#[test]
fn never_feasible_reports_least_violating() {
    for ranking in [Ranking::Deb, Ranking::AugmentedLagrangian] {
        let solver = boxed(3, 0.0, Settings { ranking, max_evaluations: Some(3000), ..Settings::default() });
        let (s, state) = run(NeverFeasible, solver);
        assert!(s.best_feasible().is_none());
        let (x, fit) = s.least_violating().unwrap();
        assert!(!fit.is_feasible());
        assert!((fit.violation - 1.0).abs() < 1e-8, "{ranking:?}: {fit:?}");
        assert!(x.iter().all(|v| (v - 0.5).abs() < 1e-3), "{x:?}");
        assert!(state.best_cost.is_infinite());
        assert_eq!(state.best_individual.as_deref(), Some(x));
        let json = serde_json::to_string(&s).unwrap();
        assert!(!json.contains("NaN"));
        let back: CmaEs = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s);
    }
}

#[test]
fn checkpoint_resume_is_bit_identical() {
    let make = || {
        let settings = Settings {
            seed: 11,
            ranking: Ranking::AugmentedLagrangian,
            ipop_restarts: 2,
            max_evaluations: Some(4000),
            ..Settings::default()
        };
        boxed(5, 2.0, settings)
    };
    let (full, full_state) = run(HalfSpace, make());
    assert!(full.generations() > 60);

    let first = Executor::new(HalfSpace, make()).configure(|s| s.max_iters(40)).run().unwrap();
    assert_eq!(first.solver.generations(), 40);
    let json = serde_json::to_string(&first.solver).unwrap();
    let solver: CmaEs = serde_json::from_str(&json).unwrap();
    assert_eq!(solver, first.solver);
    let state = solver.resume_state();
    let second = Executor::new(HalfSpace, solver).configure(|_| state).run().unwrap();

    assert_eq!(serde_json::to_string(&second.solver).unwrap(), serde_json::to_string(&full).unwrap());
    assert_eq!(second.solver, full);
    assert_eq!(second.state.iter, full_state.iter);
    assert_eq!(second.state.best_cost.to_bits(), full_state.best_cost.to_bits());
    assert_eq!(second.state.best_individual, full_state.best_individual);
}

#[test]
fn ipop_restarts_double_lambda() {
    // Rastrigin-like multimodal function: runs end on TolFun/stagnation and restart.
    struct Rastrigin;
    impl CostFunction for Rastrigin {
        type Param = Vec<f64>;
        type Output = Fitness;
        fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
            let f = x.iter().map(|v| v * v - 10.0 * (2.0 * std::f64::consts::PI * v).cos() + 10.0).sum();
            Ok(Fitness::feasible(f))
        }
    }
    let solver = boxed(3, 3.0, Settings { sigma0: 0.3, ipop_restarts: 3, tol_fun: 1e-9, ..Settings::default() });
    let (s, _) = run(Rastrigin, solver);
    assert_eq!(s.restarts(), 3);
    assert_eq!(s.stop_reason(), Some(Stop::MaxRestarts));
    assert_eq!(s.run_stops().len(), 4);
    let lambdas: Vec<usize> = s.history().iter().map(|g| g.population_size).collect();
    assert_eq!(lambdas.first(), Some(&7));
    assert_eq!(lambdas.last(), Some(&56));
    assert_eq!(s.population_size(), 56);
}

#[test]
fn budget_is_never_exceeded() {
    for ranking in [Ranking::Deb, Ranking::AugmentedLagrangian] {
        let settings = Settings { ranking, max_evaluations: Some(500), ipop_restarts: 5, ..Settings::default() };
        let (s, _) = run(Plain::new(Func::Rosenbrock, 5), boxed(5, 1.0, settings));
        assert!(s.evaluations() <= 500);
        assert!(s.evaluations() + s.settings().evaluations_per_generation(s.population_size()) > 500);
        assert_eq!(s.stop_reason(), Some(Stop::Budget));
    }
    // A budget smaller than one generation stops before evaluating anything.
    let solver = boxed(5, 1.0, Settings { max_evaluations: Some(3), ..Settings::default() });
    let (s, state) = run(Plain::new(Func::Sphere, 5), solver);
    assert_eq!(s.evaluations(), 0);
    assert_eq!(s.stop_reason(), Some(Stop::Budget));
    assert!(state.termination_status.terminated());
}

#[test]
fn nan_and_inf_fitness_do_not_panic() {
    struct Wild;
    impl CostFunction for Wild {
        type Param = Vec<f64>;
        type Output = Fitness;
        fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
            Ok(match (x[0] * 10.0).floor() as i64 % 4 {
                0 => Fitness::new(f64::NAN, 0.0, 0.0),
                1 => Fitness::diverged(),
                2 => Fitness::new(1.0, f64::NAN, f64::NEG_INFINITY),
                _ => Fitness::feasible(x[1].abs()),
            })
        }
    }
    for ranking in [Ranking::Deb, Ranking::AugmentedLagrangian] {
        let settings = Settings { ranking, max_evaluations: Some(2000), ipop_restarts: 2, ..Settings::default() };
        let solver = boxed(2, 0.0, settings);
        let (s, _) = run(Wild, solver);
        assert!(s.stop_reason().is_some());
        let json = serde_json::to_string(&s).unwrap();
        let back: CmaEs = serde_json::from_str(&json).unwrap();
        assert_eq!(serde_json::to_string(&back).unwrap(), json);
    }
    // Everything diverges: flat fitness, still no panic and in-box points.
    struct AllInf;
    impl CostFunction for AllInf {
        type Param = Vec<f64>;
        type Output = Fitness;
        fn cost(&self, _x: &Vec<f64>) -> Result<Fitness, Error> {
            Ok(Fitness::diverged())
        }
    }
    let (s, _) = run(AllInf, boxed(3, 0.0, Settings { max_evaluations: Some(2000), ..Settings::default() }));
    assert!(s.best_feasible().is_none());
    let (x, _) = s.least_violating().unwrap();
    assert!(x.iter().all(|v| (-5.0..=5.0).contains(v)));
    let json = serde_json::to_string(&s).unwrap();
    let back: CmaEs = serde_json::from_str(&json).unwrap();
    assert_eq!(back, s);
}

#[test]
fn bound_transform_is_inverse_and_in_box() {
    let b = Bounds { lower: vec![0.0], upper: vec![10.0] };
    for k in -2000..=2000 {
        let x = f64::from(k) * 0.0137;
        let y = b.phenotype_of(0, x);
        assert!((0.0..=10.0).contains(&y));
        let back = b.phenotype_of(0, b.genotype_of(0, y));
        assert!((back - y).abs() < 1e-12, "x = {x}, y = {y}, back = {back}");
    }
    assert_eq!(b.phenotype_of(0, 3.0).to_bits(), 3.0_f64.to_bits());
    assert!((b.phenotype_of(0, 10.5) - 10.0).abs() < 1e-15);
    assert!((b.phenotype_of(0, -0.5)).abs() < 1e-15);
}

#[test]
fn default_population_size_rounds_up_to_threads() {
    assert_eq!(default_population_size(10, 1), 10);
    assert_eq!(default_population_size(10, 4), 12);
    assert_eq!(default_population_size(2, 2), 6);
    assert_eq!(default_population_size(1, 0), 4);
    assert_eq!(default_population_size(30, 8), 16);
}

#[test]
fn bad_settings_name_the_setting() {
    let msg = |settings: Settings| CmaEs::new(vec![1.0, 2.0], None, settings).unwrap_err().to_string();
    let d = Settings::default;
    assert!(msg(Settings { population_size: Some(1), ..d() }).contains("population_size"));
    assert!(msg(Settings { population_size: Some(MAX_POPULATION_SIZE + 1), ..d() }).contains("population_size"));
    assert!(msg(Settings { sigma0: 0.0, ..d() }).contains("sigma0"));
    assert!(msg(Settings { sigma0: f64::NAN, ..d() }).contains("sigma0"));
    assert!(msg(Settings { sigma0: -1.0, ..d() }).contains("sigma0"));
    assert!(msg(Settings { max_evaluations: Some(0), ..d() }).contains("max_evaluations"));
    assert!(msg(Settings { tol_x: Some(-1.0), ..d() }).contains("tol_x"));
    assert!(msg(Settings { tol_fun: f64::INFINITY, ..d() }).contains("tol_fun"));
    assert!(msg(Settings { max_condition: 0.5, ..d() }).contains("max_condition"));
    assert!(msg(Settings { target: Some(f64::NAN), ..d() }).contains("target"));
    assert!(msg(Settings { ipop_restarts: 31, ..d() }).contains("ipop_restarts"));
    assert!(matches!(CmaEs::new(vec![], None, d()).unwrap_err(), CmaesError::InvalidX0 { .. }));
    assert!(CmaEs::new(vec![f64::INFINITY], None, d()).unwrap_err().to_string().contains("x0[0]"));
    let bounded = |lower: Vec<f64>, upper: Vec<f64>| {
        Bounds::new(lower, upper).and_then(|b| CmaEs::new(vec![1.0, 2.0], Some(b), d())).unwrap_err()
    };
    assert_eq!(bounded(vec![0.0], vec![1.0, 2.0]), CmaesError::BoundsLength { lower: 1, upper: 2, dimension: 1 });
    assert_eq!(bounded(vec![0.0], vec![1.0]), CmaesError::BoundsLength { lower: 1, upper: 1, dimension: 2 });
    let e = bounded(vec![0.0, 3.0], vec![5.0, 3.0]);
    assert!(matches!(e, CmaesError::InvalidBound { index: 1, .. }));
    assert!(e.to_string().contains("index 1"));
    let e = bounded(vec![0.0, f64::NEG_INFINITY], vec![5.0, 3.0]);
    assert!(matches!(e, CmaesError::InvalidBound { index: 1, .. }));
    let e = bounded(vec![0.0, 3.0], vec![5.0, 4.0]);
    assert!(matches!(e, CmaesError::X0OutsideBounds { index: 1, .. }));
    let toml_like: Result<Settings, _> = serde_json::from_str(r#"{"sigma": 1.0}"#);
    assert!(toml_like.is_err());
}

#[test]
fn fitness_sanitising() {
    assert!(Fitness::feasible(1.0).is_feasible());
    assert!(!Fitness::new(f64::NAN, 0.0, 0.0).is_feasible());
    assert!(!Fitness::new(1.0, f64::NAN, 0.0).is_feasible());
    assert!(!Fitness::new(f64::INFINITY, 0.0, 0.0).is_feasible());
    assert!(Fitness::new(1.0, -1.0, -1.0).is_feasible());
    assert!(!Fitness::with_constraint(1.0, 0.5).is_feasible());
    let json = serde_json::to_string(&Fitness::diverged()).unwrap();
    assert_eq!(json, r#"{"objective":"inf","violation":"inf","constraint":"inf"}"#);
    let back: Fitness = serde_json::from_str(&json).unwrap();
    assert_eq!(back, Fitness::diverged());
}

/// Every state a run passes through (restarts, AL, the end) is accepted on resume, and an edited
/// one is refused naming the field.
#[test]
fn resumable_states_are_accepted_and_edited_ones_refused() {
    let settings = Settings {
        seed: 5,
        ranking: Ranking::AugmentedLagrangian,
        ipop_restarts: 2,
        max_evaluations: Some(3000),
        ..Settings::default()
    };
    let fresh = boxed(4, 1.0, settings);
    let (full, _) = run(HalfSpace, fresh.clone());
    assert!(full.restarts() > 0, "the run should restart at least once");
    let mut seen_restart = false;
    for generations in [1, 7, 40, full.generations() / 2, full.generations() - 1, full.generations()] {
        let res = Executor::new(HalfSpace, fresh.clone()).configure(|s| s.max_iters(generations)).run().unwrap();
        let back: CmaEs = serde_json::from_str(&serde_json::to_string(&res.solver).unwrap()).unwrap();
        back.check_resumable(&fresh).unwrap_or_else(|e| panic!("after {generations} generations: {e}"));
        seen_restart |= back.restarts() > 0;
    }
    assert!(seen_restart);
    full.check_resumable(&fresh).unwrap();

    let field = |s: &CmaEs| match s.check_resumable(&fresh).unwrap_err() {
        CmaesError::InvalidState { field, .. } => field,
        e => panic!("{e}"),
    };
    let mut s = full.clone();
    s.run.as_mut().unwrap().distribution.mean.pop();
    assert_eq!(field(&s), "run.distribution.mean");
    let mut s = full.clone();
    s.run.as_mut().unwrap().keys.deb_median.pop();
    assert_eq!(field(&s), "run.keys.deb_median");
    let mut s = full.clone();
    s.al.mu = f64::NAN;
    assert_eq!(field(&s), "al.mu");
    let mut s = full.clone();
    s.history[3].population_size += 1;
    assert_eq!(field(&s), "history[3].population_size");
    let mut s = full.clone();
    s.best_feasible = None;
    assert_eq!(field(&s), "best_feasible");
    let mut s = full.clone();
    s.x0[0] += 1.0;
    assert_eq!(field(&s), "x0[0]");
    let other = boxed(4, 1.0, Settings { seed: 6, ..fresh.settings().clone() });
    assert!(
        matches!(full.check_resumable(&other), Err(CmaesError::InvalidState { field, .. }) if field == "settings.seed")
    );
}

/// 1 + ‖x‖²: the best objective flattens towards 1 while σ contracts.
struct Offset;

impl CostFunction for Offset {
    type Param = Vec<f64>;
    type Output = Fitness;

    fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
        Ok(Fitness::feasible(1.0 + x.iter().map(|v| v * v).sum::<f64>()))
    }
}

#[test]
fn converged_stops_a_flat_run_before_the_budget_and_only_then() {
    let rule = Converged { window: 200, tolerance: 1e-6, sigma: 0.01 };
    let settings = |converged| Settings { seed: 3, max_evaluations: Some(20_000), converged, ..Settings::default() };
    let (s, _) = run(Offset, boxed(4, 2.0, settings(Some(rule))));
    assert_eq!(s.stop_reason(), Some(Stop::Converged));
    assert!(s.evaluations() < 20_000, "{} evaluations", s.evaluations());
    // When it stopped, the rule held: flat over the window and σ contracted.
    let h = s.history();
    let last = h.last().unwrap();
    let then = h.iter().rev().find(|g| g.evaluations <= last.evaluations - rule.window).unwrap();
    let (now, before) = (last.best_feasible_objective.unwrap(), then.best_feasible_objective.unwrap());
    assert!(before - now <= rule.tolerance * now, "{before} → {now}");
    assert!(last.sigma <= rule.sigma * s.settings().sigma0);
    assert!(now - 1.0 < 1e-4, "stopped far from the optimum: {now}");
    // And not a generation earlier: at the generation before, the rule did not hold.
    let prev = &h[h.len() - 2];
    let then_prev = h.iter().rev().find(|g| g.evaluations <= prev.evaluations - rule.window).unwrap();
    let flat_prev = then_prev.best_feasible_objective.unwrap() - prev.best_feasible_objective.unwrap()
        <= rule.tolerance * prev.best_feasible_objective.unwrap();
    assert!(!(flat_prev && prev.sigma <= rule.sigma * s.settings().sigma0));

    // Off, the same run goes on to another rule or the budget, through the same generations.
    let (off, _) = run(Offset, boxed(4, 2.0, settings(None)));
    assert_ne!(off.stop_reason(), Some(Stop::Converged));
    assert!(off.evaluations() > s.evaluations());
    assert_eq!(&off.history()[..h.len()], h);

    // The σ condition alone keeps a flat curve running: σ never gets below 1e-300 σ0 here.
    let strict = Converged { sigma: 1e-300, ..rule };
    let (kept, _) = run(Offset, boxed(4, 2.0, settings(Some(strict))));
    assert_ne!(kept.stop_reason(), Some(Stop::Converged));
}

#[test]
fn converged_settings_are_checked() {
    let bad = |c: Converged| CmaEs::new(vec![0.0], None, Settings { converged: Some(c), ..Settings::default() });
    let ok = Converged { window: 10, tolerance: 0.0, sigma: 1.0 };
    assert!(bad(ok).is_ok());
    for (c, field) in [
        (Converged { window: 0, ..ok }, "converged.window"),
        (Converged { tolerance: -1.0, ..ok }, "converged.tolerance"),
        (Converged { tolerance: f64::NAN, ..ok }, "converged.tolerance"),
        (Converged { sigma: 0.0, ..ok }, "converged.sigma"),
        (Converged { sigma: f64::INFINITY, ..ok }, "converged.sigma"),
    ] {
        let e = bad(c).unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    }
}
