//! What the tune CLI tests share: the small problem they tune.

/// A small tuning problem: 1 s runs, two perturbed training scenarios, λ = 8, 96 evaluations,
/// `validation` held-out scenarios; `extra` (TOML tables the test needs) is appended.
pub fn small_problem(validation: usize, extra: &str) -> String {
    format!(
        r#"set = ["sim.duration=1.0"]
[search]
budget = 96
population = 8
seed = 3
[scenarios]
count = 2
[validation]
count = {validation}
substeps = 2
{extra}"#
    )
}
