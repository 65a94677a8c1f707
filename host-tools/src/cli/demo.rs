//! `eomap demo`, the main job.

use super::data::SimulateArgs;
use super::eval::{eval, EvalOptions, RenderArgs};
use super::frontier::FrontierArgs;
use crate::eval::agreement::ToleranceFlags;
use crate::eval::methods::weights_dir;
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;

/// Scenes of the frontier's calibration set (seed 2). Twelve, the set the
/// shipped trade-off was set on, have denser traffic than most (CM's
/// aggressiveness 3.23 there, 2.63 on seed 3), so every method's points
/// landed short of their budgets elsewhere; on 60 they land nearer
/// (`docs/log/2026-12-22-model-card.md`, "The frontier, read on 60 calibration scenes").
pub const CALIBRATION_SCENES: u64 = 60;

/// `eomap demo`: a fresh synthetic validation set, the baselines, the float
/// model and the bundled int8 kernel, the agreement, pictures, and the
/// MR-aggressiveness frontier of every method, with the seen-future oracle
/// beside them as the yardstick of what better prediction of the seen
/// vehicles could buy.
#[derive(Args, Clone, Debug)]
pub struct DemoArgs {
    /// Folder for everything the demo writes.
    #[arg(long, default_value = "eomap-demo")]
    pub out: PathBuf,
    /// Scenes to simulate.
    #[arg(long, default_value_t = 40, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub scenes: u64,
    /// Seed of the fresh set.
    #[arg(long, default_value_t = 2027)]
    pub seed: u64,
}

impl DemoArgs {
    /// Runs the demo.
    pub fn run(&self) -> Result<()> {
        let (out, scenes, seed) = (self.out.as_path(), self.scenes, self.seed);
        let float = weights_dir().join("eomap-f32.safetensors");
        let int8 = weights_dir().join("eomap-int8.bin");
        for p in [&float, &int8] {
            if !p.exists() {
                bail!("{} is missing: the demo needs the shipped weights", p.display());
            }
        }
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let data = out.join("data");
        println!("== 1. simulate {scenes} fresh scenes (seed {seed})");
        SimulateArgs {
            scenes,
            seed,
            out: data.clone(),
            scenes_out: None,
            shard_size: 4096,
            occlusion: false,
        }
        .run()?;
        println!("\n== 2. metrics of the physics baselines, the float model and the int8 kernel, and their agreement");
        let dump = out.join("predictions.safetensors");
        let ok = eval(
            &data,
            &EvalOptions {
                baselines: true,
                v_in: None,
                float: Some(&float),
                int8: Some(&int8),
                json: Some(&out.join("metrics.json")),
                dump: Some(&dump),
                tolerances: Some(ToleranceFlags::default()),
            },
        )?;
        println!("\n== 3. pictures");
        RenderArgs {
            data: data.clone(),
            out: out.join("pictures"),
            limit: 8,
            dump: Some(dump),
        }
        .run()?;
        println!(
            "\n== 4. the MR-aggressiveness frontier: operating points chosen on a calibration set \
             ({CALIBRATION_SCENES} scenes of seed 2), read on the fresh set"
        );
        let calib = out.join("calib");
        SimulateArgs {
            scenes: CALIBRATION_SCENES,
            seed: 2,
            out: calib.clone(),
            scenes_out: None,
            shard_size: 4096,
            occlusion: false,
        }
        .run()?;
        FrontierArgs {
            data: data.clone(),
            calib,
            float: Some(float.clone()),
            int8: Some(int8.clone()),
            out: out.to_path_buf(),
            floor: false,
            oracle: true,
        }
        .run()?;
        println!(
            "\ndemo written to {} (metrics.json, predictions.safetensors, pictures/, frontier.json, frontier.png, frontier.svg)",
            out.display()
        );
        if !ok {
            println!(
                "note: outside at least one tolerance of `eomap check` on this set (see above and weights/MODEL.md)"
            );
        }
        Ok(())
    }
}
