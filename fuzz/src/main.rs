//! `eomap-fuzz`: run mutation campaigns against eomap's readers.

use clap::Parser;
use eomap_fuzz::{campaign, targets};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(about = "Mutation fuzzing of eomap's readers: blob, wire, tfrecord, shard")]
struct Args {
    /// Targets to run (default: all).
    targets: Vec<String>,
    /// Executions per target.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u64).range(1..))]
    runs: u64,
    /// Seed of the mutations (the same seed replays the same campaign).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=256))]
    threads: u64,
    /// Where crashing inputs are saved.
    #[arg(long, default_value = "fuzz/crashes")]
    crashes: PathBuf,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let mut crashed = false;
    for (name, target) in targets::all() {
        if !args.targets.is_empty() && !args.targets.iter().any(|t| t == name) {
            continue;
        }
        let target = match target {
            Ok(t) => t,
            Err(why) if std::env::var_os("EOMAP_REQUIRE_DATA").is_some() => {
                println!("== {name}: FAILED: {why} (EOMAP_REQUIRE_DATA is set)");
                crashed = true;
                continue;
            }
            Err(why) => {
                println!("== {name}: SKIP: {why}");
                continue;
            }
        };
        let r = campaign(
            target.as_ref(),
            args.runs,
            args.seed,
            args.threads as usize,
            &args.crashes,
        );
        println!(
            "== {name}: {} executions in {:.1} s, {:.0} per second, {} crashes",
            r.executions,
            r.seconds,
            r.executions as f64 / r.seconds.max(1e-9),
            r.crashes.len()
        );
        for (outcome, n) in &r.outcomes {
            println!("   {n:>12}  {outcome}");
        }
        for c in &r.crashes {
            println!("   crash saved: {}", c.display());
        }
        crashed |= !r.crashes.is_empty();
    }
    if crashed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
