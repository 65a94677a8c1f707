//! The `eomap` command. See `eomap --help` and the README.

use clap::{Parser, Subcommand};
use eomap_tools::commands;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "eomap",
    version,
    about = "Earliest occupancy maps: data, evaluation and pictures for the eomap kernel"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate traffic scenes with unseen vehicles and write samples as dataset shards.
    Simulate {
        /// Number of scenes.
        #[arg(long, default_value_t = 100)]
        scenes: u64,
        /// Random seed: the same seed gives the same data.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output directory for the shards.
        #[arg(long)]
        out: PathBuf,
        /// Also write the world scenes as JSON lines here.
        #[arg(long)]
        scenes_out: Option<PathBuf>,
        /// Samples per shard file.
        #[arg(long, default_value_t = 4096)]
        shard_size: usize,
    },
    /// Turn world scenes (JSON lines) into samples and shards.
    Samples {
        /// JSON-lines scene file.
        #[arg(long)]
        input: PathBuf,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Print the metrics table: physics baselines and models on a data set.
    Eval {
        /// Data directory (or one shard).
        #[arg(long)]
        data: PathBuf,
        /// Evaluate the four physics baselines.
        #[arg(long)]
        baselines: bool,
        /// Write the metrics as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write truth and predictions as a safetensors dump here.
        #[arg(long)]
        dump: Option<PathBuf>,
    },
    /// Draw PNG pictures of samples: input, truth, baseline predictions, unseen vehicles.
    Render {
        /// Data directory (or one shard).
        #[arg(long)]
        data: PathBuf,
        /// Output directory for the pictures.
        #[arg(long)]
        out: PathBuf,
        /// Pictures to draw (the first N samples with unseen vehicles, then others).
        #[arg(long, default_value_t = 8)]
        limit: usize,
        /// Draw predictions from this `eval --dump` file instead of computing the baselines.
        #[arg(long)]
        dump: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate {
            scenes,
            seed,
            out,
            scenes_out,
            shard_size,
        } => commands::simulate(scenes, seed, &out, scenes_out.as_deref(), shard_size),
        Command::Samples { input, out } => commands::samples_from_scenes(&input, &out),
        Command::Eval {
            data,
            baselines,
            json,
            dump,
        } => commands::eval(&data, baselines, json.as_deref(), dump.as_deref()),
        Command::Render { data, out, limit, dump } => commands::render(&data, &out, limit, dump.as_deref()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
