//! `eomap margin`: a safety margin on the float head, calibrated on held-out data.

use crate::data::shard;
use crate::float::margin::{calibrate, Target};
use crate::float::model::{read_metadata, FloatModel, CDF_LAMBDA_KEY};
use crate::io::PendingFile;
use anyhow::{bail, Context, Result};
use candle_core::Device;
use clap::Args;
use std::path::PathBuf;

/// Move the map to an operating point on held-out data (MR at most a target, or aggressiveness): the head's bias, or a distributional head's trade-off.
#[derive(Args, Clone, Debug)]
pub struct MarginArgs {
    /// Float weights (safetensors).
    #[arg(long)]
    pub weights: PathBuf,
    /// Calibration data directory (not the set you report on).
    #[arg(long)]
    pub calib: PathBuf,
    /// Target missing rate, %: the least aggressive map that meets it.
    #[arg(long, value_parser = crate::flags::share_percent, required_unless_present = "max_aggr", conflicts_with = "max_aggr")]
    pub max_mr: Option<f64>,
    /// Target aggressiveness: the lowest MR within it (the bias may also be raised).
    #[arg(long, value_parser = aggressiveness)]
    pub max_aggr: Option<f64>,
    /// Where the shifted weights go.
    #[arg(long)]
    pub out: PathBuf,
}

impl MarginArgs {
    /// Calibrates and writes the shifted weights.
    pub fn run(&self) -> Result<()> {
        let (weights, calib, out) = (self.weights.as_path(), self.calib.as_path(), self.out.as_path());
        let target = match (self.max_mr, self.max_aggr) {
            (Some(mr), None) => Target::MaxMr(mr),
            (None, Some(a)) => Target::MaxAggressiveness(a),
            _ => bail!("give one of --max-mr and --max-aggr"),
        };
        let mut pending = PendingFile::create(out)?;
        let model = FloatModel::load(weights, &Device::Cpu)?;
        let data = shard::read_dir(calib)?;
        let m = calibrate(&model, &data, target).with_context(|| format!("calibrating on {}", calib.display()))?;
        let moved = match m.lambda {
            None => format!("head bias lowered by {:+.3} logits", m.shift),
            Some(lambda) => format!("trade-off lambda {lambda:.4e} (earlier by ln {:+.3})", m.shift),
        };
        println!("{moved} ({} samples of {})", data.len(), calib.display());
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
        match m.lambda {
            None => meta.insert("margin_shift_logits".into(), format!("{:.4}", m.shift)),
            Some(lambda) => meta.insert(CDF_LAMBDA_KEY.into(), lambda.to_string()),
        };
        match target {
            Target::MaxMr(mr) => meta.insert("margin_max_mr_percent".into(), format!("{mr}")),
            Target::MaxAggressiveness(a) => meta.insert("margin_max_aggressiveness".into(), format!("{a}")),
        };
        meta.insert("margin_calibration".into(), data.source.clone());
        pending.set(&model.to_bytes(&meta)?)?;
        pending.persist()?;
        println!("wrote {}", out.display());
        Ok(())
    }
}

/// An aggressiveness target: finite, 0 to 31.
fn aggressiveness(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if !v.is_finite() || !(0.0..=31.0).contains(&v) {
        return Err(format!("must be in 0..=31 steps, not {s}"));
    }
    Ok(v)
}
