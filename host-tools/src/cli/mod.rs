//! The `eomap` command: one clap `Args` struct and `run()` per subcommand,
//! on top of the library. Nothing below depends on this module.

pub mod blob;
pub mod data;
pub mod demo;
pub mod eval;
pub mod firmware;
pub mod frontier;
pub mod margin;
pub mod quantize;
pub mod report;
pub mod sign;

use crate::float::train::TrainConfig;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// The command line.
#[derive(Parser)]
#[command(
    name = "eomap",
    version,
    about = "Earliest occupancy maps: data, evaluation and pictures for the eomap kernel"
)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate traffic scenes with unseen vehicles and write samples as dataset shards.
    Simulate(data::SimulateArgs),
    /// Import recorded traffic (WOMD TFRecord or JSON, ScenarioNet pickles, Argoverse 2 sensor logs and
    /// forecasting scenarios, CommonRoad XML) as samples, the format told from each file.
    Import(data::ImportArgs),
    /// `import --format womd-tfrecord`: Waymo Open Motion Dataset TFRecords, a sample at every step 20..=60.
    ImportWomd(data::ImportWomdArgs),
    /// Turn world scenes (JSON lines) into samples and shards.
    Samples(data::SamplesArgs),
    /// Train the float model with the paper's losses (resumes from OUT.ckpt.safetensors if present).
    Train(TrainConfig),
    /// Print the metrics table: physics baselines and models on a data set.
    Eval(eval::EvalArgs),
    /// Shift the head's bias to an operating point on held-out data (--max-mr or --max-aggr).
    Margin(margin::MarginArgs),
    /// Quantize float weights to the kernel's int8 blob.
    Quantize(quantize::QuantizeArgs),
    /// Rewrite an older blob (format 1 or 2) in the current format: the same
    /// numbers, so the same maps, bit for bit.
    UpgradeBlob(blob::UpgradeBlobArgs),
    /// Write the float model as an ONNX graph (opset 17): input `raster` [batch, 8, 64, 64] (raster / 127),
    /// output `eom_steps` [batch, 64, 64] (steps of 0.1 s, known-occupied cells 0).
    ExportOnnx(blob::ExportOnnxArgs),
    /// Make an Ed25519 key pair for signing blobs (the secret written owner-only, never printed).
    Keygen(sign::KeygenArgs),
    /// Sign a blob: the signature file firmware checks before it parses the blob.
    Sign(sign::SignArgs),
    /// Check a blob's signature as the device does; exits 1 when refused.
    Verify(sign::VerifyArgs),
    /// Check that the int8 kernel agrees with the float model; exits 1 outside tolerance.
    Check(eval::CheckArgs),
    /// Every method's MR-aggressiveness frontier: operating points chosen on --calib, read on --data, and each method's best case on --data.
    Frontier(frontier::FrontierArgs),
    /// Build the Cortex-M7 firmware with baked scenes, run it under QEMU, compare with the host.
    Firmware(firmware::FirmwareArgs),
    /// The main job: fresh synthetic data, baselines, float and int8 models, agreement, pictures, frontier.
    Demo(demo::DemoArgs),
    /// Draw PNG pictures of samples: input, truth, baseline predictions, unseen vehicles.
    Render(eval::RenderArgs),
    /// Check the documents' tables against the committed results (`--write`: rewrite them); exits 1 when stale.
    Report(report::ReportArgs),
}

/// Parses the command line and runs the subcommand: exit 0 on success, 1
/// when a check fails (`check`, `firmware`), 2 on an error (printed).
pub fn main() -> ExitCode {
    crate::keep_freed_memory();
    let passed = |r: anyhow::Result<()>| r.map(|()| true);
    let result = match Cli::parse().command {
        Command::Simulate(a) => passed(a.run()),
        Command::Import(a) => passed(a.run()),
        Command::ImportWomd(a) => passed(a.run()),
        Command::Samples(a) => passed(a.run()),
        Command::Train(cfg) => passed(train(&cfg)),
        Command::Eval(a) => passed(a.run()),
        Command::Margin(a) => passed(a.run()),
        Command::Quantize(a) => passed(a.run()),
        Command::UpgradeBlob(a) => passed(a.run()),
        Command::ExportOnnx(a) => passed(a.run()),
        Command::Check(a) => a.run(),
        Command::Keygen(a) => passed(a.run()),
        Command::Sign(a) => passed(a.run()),
        Command::Verify(a) => a.run(),
        Command::Frontier(a) => passed(a.run()),
        Command::Firmware(a) => a.run(),
        Command::Demo(a) => passed(a.run()),
        Command::Render(a) => passed(a.run()),
        Command::Report(a) => a.run(),
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// `eomap train`, and the validation line it ends with.
fn train(cfg: &TrainConfig) -> anyhow::Result<()> {
    if let Some(row) = crate::float::train::train(cfg)? {
        println!(
            "validation: MR {:.2}%  UR0.3 {:.1}%  UR0.5 {:.1}%  UR0.7 {:.1}%  aggressiveness {:.2}",
            row.mr, row.ur_03, row.ur_05, row.ur_07, row.aggressiveness
        );
    }
    Ok(())
}
