//! `bound`: the old name of `mintorque`, kept so scripts keep working; it says so and runs it.
//! (The benchmark is a local optimum, not a certified lower bound, hence the new name.)

#[path = "mintorque.rs"]
mod mintorque;

fn main() -> std::process::ExitCode {
    eprintln!("warning: `bound` is deprecated and will be removed; run `mintorque` (same flags)");
    mintorque::main()
}
