//! `eomap margin`: a safety margin on the float head, calibrated on held-out data.

use crate::data::shard;
use crate::float::margin::calibrate;
use crate::float::model::{read_metadata, FloatModel};
use crate::io::PendingFile;
use anyhow::{bail, Context, Result};
use candle_core::Device;
use clap::Args;
use std::path::PathBuf;

/// Lower the head's bias until the float model's MR on held-out data is at most a target.
#[derive(Args, Clone, Debug)]
pub struct MarginArgs {
    /// Float weights (safetensors).
    #[arg(long)]
    pub weights: PathBuf,
    /// Calibration data directory (not the set you report on).
    #[arg(long)]
    pub calib: PathBuf,
    /// Target missing rate, %.
    #[arg(long, value_parser = crate::flags::share_percent)]
    pub max_mr: f64,
    /// Where the shifted weights go.
    #[arg(long)]
    pub out: PathBuf,
}

impl MarginArgs {
    /// Calibrates and writes the shifted weights.
    pub fn run(&self) -> Result<()> {
        let (weights, calib, max_mr, out) = (
            self.weights.as_path(),
            self.calib.as_path(),
            self.max_mr,
            self.out.as_path(),
        );
        if !(0.0..=100.0).contains(&max_mr) {
            bail!("--max-mr must be a share in 0..=100 %, not {max_mr}");
        }
        let mut pending = PendingFile::create(out)?;
        let model = FloatModel::load(weights, &Device::Cpu)?;
        let data = shard::read_dir(calib)?;
        let m = calibrate(&model, &data, max_mr).with_context(|| format!("calibrating on {}", calib.display()))?;
        println!(
            "head bias lowered by {:.3} logits ({} samples of {})",
            m.shift,
            data.len(),
            calib.display()
        );
        println!(
            "{:<8} {:>7} {:>7} {:>7} {:>7} {:>7}",
            "", "MR %", "Aggr", "UR0.3", "UR0.5", "UR0.7"
        );
        for (name, r) in [("before", m.before), ("after", m.after)] {
            println!(
                "{name:<8} {:>7.3} {:>7.3} {:>7.1} {:>7.1} {:>7.1}",
                r.mr, r.aggressiveness, r.ur_03, r.ur_05, r.ur_07
            );
        }
        // The training record carries over, so the shipped file still says how it was trained.
        let mut meta = read_metadata(weights)?;
        meta.insert("margin_from".into(), weights.display().to_string());
        meta.insert("margin_shift_logits".into(), format!("{:.4}", m.shift));
        meta.insert("margin_max_mr_percent".into(), format!("{max_mr}"));
        meta.insert("margin_calibration".into(), data.source.clone());
        pending.set(&model.to_bytes(&meta)?)?;
        pending.persist()?;
        println!("wrote {}", out.display());
        Ok(())
    }
}
