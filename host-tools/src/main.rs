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
        #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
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
        #[arg(long, default_value_t = 4096, value_parser = shard_size)]
        shard_size: usize,
    },
    /// Import Waymo Open Motion Dataset scenarios (TFRecord) as samples at every present step 20..=60.
    ImportWomd {
        /// TFRecord files.
        #[arg(long, num_args = 1.., required = true)]
        input: Vec<PathBuf>,
        /// Output directory for the shards.
        #[arg(long)]
        out: PathBuf,
        /// Also write the world scenes as JSON lines here.
        #[arg(long)]
        scenes_out: Option<PathBuf>,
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
    /// Train the float model with the paper's losses (resumes from OUT.ckpt.safetensors if present).
    Train {
        /// Training data directory.
        #[arg(long)]
        data: PathBuf,
        /// Where the weights go (safetensors).
        #[arg(long)]
        out: PathBuf,
        /// Validation data, evaluated after every epoch.
        #[arg(long)]
        val: Option<PathBuf>,
        /// Passes over the training data.
        #[arg(long, default_value_t = 4, value_parser = at_least_one)]
        epochs: usize,
        /// Seed of initialisation and shuffling.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Samples per step.
        #[arg(long, default_value_t = 16, value_parser = at_least_one)]
        batch: usize,
        /// Adam learning rate.
        #[arg(long, default_value_t = 1e-4, value_parser = learning_rate)]
        lr: f64,
        /// Leave out a loss term or the attention unit (the paper's Table 3).
        #[arg(long, value_enum)]
        ablate: Option<eomap_tools::float::train::Ablation>,
        /// Use at most this many training samples.
        #[arg(long, value_parser = at_least_one)]
        max_samples: Option<usize>,
        /// Stop after this many steps.
        #[arg(long, value_parser = at_least_one)]
        max_steps: Option<usize>,
        /// Learning-rate schedule over the run (its length: --max-steps, or all epochs).
        #[arg(long, value_enum, default_value_t)]
        schedule: eomap_tools::float::train::Schedule,
        /// Steps between checkpoints (and rows of the training curve); every epoch ends with one too.
        #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..))]
        checkpoint_every: u64,
    },
    /// Print the metrics table: physics baselines and models on a data set.
    Eval {
        /// Data directory (or one shard).
        #[arg(long)]
        data: PathBuf,
        /// Evaluate the four physics baselines.
        #[arg(long)]
        baselines: bool,
        /// Evaluate these float weights (safetensors).
        #[arg(long)]
        float: Option<PathBuf>,
        /// Evaluate this int8 blob with the no_std kernel.
        #[arg(long)]
        int8: Option<PathBuf>,
        /// Write the metrics as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write truth and predictions as a safetensors dump here.
        #[arg(long)]
        dump: Option<PathBuf>,
    },
    /// Lower the head's bias until the float model's MR on held-out data is at most a target.
    Margin {
        /// Float weights (safetensors).
        #[arg(long)]
        weights: PathBuf,
        /// Calibration data directory (not the set you report on).
        #[arg(long)]
        calib: PathBuf,
        /// Target missing rate, %.
        #[arg(long, value_parser = share_percent)]
        max_mr: f64,
        /// Where the shifted weights go.
        #[arg(long)]
        out: PathBuf,
    },
    /// Quantize float weights to the kernel's int8 blob.
    Quantize {
        /// Float weights (safetensors).
        #[arg(long)]
        weights: PathBuf,
        /// Calibration data directory.
        #[arg(long)]
        calib: PathBuf,
        /// Where the blob goes.
        #[arg(long)]
        out: PathBuf,
        /// Lower the head so int8 is later than float on at most 0.1% of calibration cells.
        #[arg(long, conflicts_with = "max_later")]
        safe: bool,
        /// Lower the head so int8 is later than float on at most this share (%) of calibration cells.
        #[arg(long, default_value_t = eomap_tools::quantize::DEFAULT_MAX_LATER_PERCENT, value_parser = share_percent)]
        max_later: f64,
        /// Calibration samples used at most.
        #[arg(long, default_value_t = 512, value_parser = at_least_one)]
        limit: usize,
    },
    /// Rewrite a version-1 blob (weights `[out][in][ky][kx]`) in the current
    /// format: the same numbers, so the same maps, bit for bit.
    UpgradeBlob {
        /// The version-1 blob.
        #[arg(long)]
        input: PathBuf,
        /// Where the upgraded blob goes.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write the float model as an ONNX graph (opset 17): input `raster` [batch, 8, 64, 64] (raster / 127),
    /// output `eom_steps` [batch, 64, 64] (steps of 0.1 s, known-occupied cells 0).
    ExportOnnx {
        /// Float weights (safetensors).
        #[arg(long)]
        weights: PathBuf,
        /// Where the ONNX file goes.
        #[arg(long)]
        out: PathBuf,
    },
    /// Check that the int8 kernel agrees with the float model; exits 1 outside tolerance.
    Check {
        /// Data directory.
        #[arg(long)]
        data: PathBuf,
        /// Float weights.
        #[arg(long)]
        float: PathBuf,
        /// int8 blob.
        #[arg(long)]
        int8: PathBuf,
        /// Largest |MR(int8) - MR(float)| in percentage points.
        #[arg(long, default_value_t = 0.1, value_parser = share_percent)]
        max_dmr: f64,
        /// Largest |UR(int8) - UR(float)| in points, for every alpha.
        #[arg(long, default_value_t = 1.0, value_parser = share_percent)]
        max_dur: f64,
        /// Largest share of cells where int8 is later than float, %.
        #[arg(long, default_value_t = 0.5, value_parser = share_percent)]
        max_later: f64,
    },
    /// Build the Cortex-M7 firmware with baked scenes, run it under QEMU, compare with the host.
    Firmware {
        /// World scenes (JSON lines, as `simulate --scenes-out` writes); default: a fresh simulation.
        #[arg(long)]
        data: Option<PathBuf>,
        /// Number of scenes to bake in.
        #[arg(long, default_value_t = 8, value_parser = firmware_scenes)]
        scenes: usize,
        /// Blob to run (default: the bundled one).
        #[arg(long)]
        blob: Option<PathBuf>,
        /// Seed of the fresh simulation.
        #[arg(long, default_value_t = 9001)]
        seed: u64,
    },
    /// The main job: fresh synthetic data, baselines, float and int8 models, agreement, pictures.
    Demo {
        /// Folder for everything the demo writes.
        #[arg(long, default_value = "eomap-demo")]
        out: PathBuf,
        /// Scenes to simulate.
        #[arg(long, default_value_t = 40, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
        scenes: u64,
        /// Seed of the fresh set.
        #[arg(long, default_value_t = 2027)]
        seed: u64,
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
        #[arg(long, default_value_t = 8, value_parser = at_least_one)]
        limit: usize,
        /// Draw predictions from this `eval --dump` file instead of computing the baselines.
        #[arg(long)]
        dump: Option<PathBuf>,
    },
}

/// A count of at least 1 (0 would train, calibrate or draw nothing and still write).
fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(format!("not a count: {e}")),
    }
}

/// Samples per shard: 1 to `shard::MAX_SHARD_SAMPLES`.
fn shard_size(s: &str) -> Result<usize, String> {
    let n = at_least_one(s)?;
    let max = eomap_tools::data::shard::MAX_SHARD_SAMPLES;
    if n > max {
        return Err(format!("at most {max} samples per shard"));
    }
    Ok(n)
}

/// Scenes baked into the firmware: 1 to 64 (they live in its flash).
fn firmware_scenes(s: &str) -> Result<usize, String> {
    let n = at_least_one(s)?;
    if n > 64 {
        return Err("at most 64 scenes fit the firmware".into());
    }
    Ok(n)
}

/// A finite share in percent, 0 to 100 (a tolerance or a target).
fn share_percent(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if !v.is_finite() || !(0.0..=100.0).contains(&v) {
        return Err(format!("must be a finite share in 0..=100 %, not {s}"));
    }
    Ok(v)
}

/// A learning rate: finite, above 0, at most 1.
fn learning_rate(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if !v.is_finite() || v <= 0.0 || v > 1.0 {
        return Err(format!("must be in (0, 1], not {s}"));
    }
    Ok(v)
}

fn main() -> ExitCode {
    eomap_tools::keep_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate {
            scenes,
            seed,
            out,
            scenes_out,
            shard_size,
        } => commands::simulate(scenes, seed, &out, scenes_out.as_deref(), shard_size),
        Command::ImportWomd { input, out, scenes_out } => commands::import_womd(&input, &out, scenes_out.as_deref()),
        Command::Samples { input, out } => commands::samples_from_scenes(&input, &out),
        Command::Train {
            data,
            out,
            val,
            epochs,
            seed,
            batch,
            lr,
            ablate,
            max_samples,
            max_steps,
            schedule,
            checkpoint_every,
        } => {
            let cfg = eomap_tools::float::train::TrainConfig {
                data,
                val,
                out,
                epochs,
                seed,
                batch,
                lr,
                ablate,
                max_samples,
                checkpoint_every: checkpoint_every as usize,
                max_steps,
                schedule,
            };
            eomap_tools::float::train::train(&cfg).map(|row| {
                if let Some(row) = row {
                    println!(
                        "validation: MR {:.2}%  UR0.3 {:.1}%  UR0.5 {:.1}%  UR0.7 {:.1}%  aggressiveness {:.2}",
                        row.mr, row.ur_03, row.ur_05, row.ur_07, row.aggressiveness
                    )
                }
            })
        }
        Command::Eval {
            data,
            baselines,
            float,
            int8,
            json,
            dump,
        } => {
            let o = commands::EvalOptions {
                baselines,
                float: float.as_deref(),
                int8: int8.as_deref(),
                json: json.as_deref(),
                dump: dump.as_deref(),
                tolerances: None,
            };
            commands::eval(&data, &o).map(|_| ())
        }
        Command::Demo { out, scenes, seed } => commands::demo(&out, scenes, seed),
        Command::Firmware {
            data,
            scenes,
            blob,
            seed,
        } => match eomap_tools::firmware::firmware(data.as_deref(), scenes, blob.as_deref(), seed) {
            Ok(true) => Ok(()),
            Ok(false) => return ExitCode::from(1),
            Err(e) => Err(e),
        },
        Command::Margin {
            weights,
            calib,
            max_mr,
            out,
        } => eomap_tools::float::margin::run(&weights, &calib, max_mr, &out),
        Command::Quantize {
            weights,
            calib,
            out,
            safe,
            max_later,
            limit,
        } => {
            let max_later = if safe {
                eomap_tools::quantize::SAFE_LATER_PERCENT
            } else {
                max_later
            };
            commands::quantize(&weights, &calib, &out, max_later, limit)
        }
        Command::UpgradeBlob { input, out } => commands::upgrade_blob(&input, &out),
        Command::ExportOnnx { weights, out } => eomap_tools::float::onnx::export(&weights, &out),
        Command::Check {
            data,
            float,
            int8,
            max_dmr,
            max_dur,
            max_later,
        } => {
            let o = commands::EvalOptions {
                float: Some(&float),
                int8: Some(&int8),
                tolerances: Some(commands::Tolerances {
                    max_dmr,
                    max_dur,
                    max_later,
                }),
                ..Default::default()
            };
            match commands::eval(&data, &o) {
                Ok(true) => Ok(()),
                Ok(false) => return ExitCode::from(1),
                Err(e) => Err(e),
            }
        }
        Command::Render { data, out, limit, dump } => commands::render(&data, &out, limit, dump.as_deref()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
