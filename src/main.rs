//! The `coopmerge` command line: rollouts of scene files, evaluation of policies, benchmarks.

mod cli;

fn main() {
    if let Err(e) = cli::run() {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}
