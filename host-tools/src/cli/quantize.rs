//! `eomap quantize`: float weights to the kernel's int8 blob, with the report.

use crate::data::shard;
use crate::float::model::FloatModel;
use crate::io::PendingFile;
use crate::quantize::{DEFAULT_MAX_LATER_PERCENT, SAFE_LATER_PERCENT};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;

/// `eomap quantize`.
#[derive(Args, Clone, Debug)]
pub struct QuantizeArgs {
    /// Float weights (safetensors).
    #[arg(long)]
    pub weights: PathBuf,
    /// Calibration data directory.
    #[arg(long)]
    pub calib: PathBuf,
    /// Where the blob goes.
    #[arg(long)]
    pub out: PathBuf,
    /// Lower the head so int8 is later than float on at most 0.1% of calibration cells.
    #[arg(long, conflicts_with = "max_later")]
    pub safe: bool,
    /// Lower the head so int8 is later than float on at most this share (%) of calibration cells.
    #[arg(long, default_value_t = DEFAULT_MAX_LATER_PERCENT, value_parser = crate::flags::share_percent)]
    pub max_later: f64,
    /// Calibration samples used at most.
    #[arg(long, default_value_t = 512, value_parser = crate::flags::at_least_one)]
    pub limit: usize,
}

impl QuantizeArgs {
    /// Quantizes and writes the blob.
    pub fn run(&self) -> Result<()> {
        let (weights, calib, out, limit) = (
            self.weights.as_path(),
            self.calib.as_path(),
            self.out.as_path(),
            self.limit,
        );
        let max_later_percent = if self.safe { SAFE_LATER_PERCENT } else { self.max_later };
        let mut pending = PendingFile::create(out)?;
        let model = FloatModel::load(weights, &candle_core::Device::Cpu)?;
        crate::quantize::ensure_whole_network(&model).with_context(|| format!("quantizing {}", weights.display()))?;
        let data = shard::read_dir(calib)?;
        if data.is_empty() {
            bail!("the calibration set {} is empty", calib.display());
        }
        if !(0.0..=100.0).contains(&max_later_percent) {
            bail!("--max-later must be a share in 0..=100 %, not {max_later_percent}");
        }
        let q = crate::quantize::quantize(&model, &data, limit, max_later_percent)?;
        pending.set(&q.blob)?;
        pending.persist()?;
        println!(
            "activation ranges tried on {} calibration samples:",
            data.len().min(limit)
        );
        println!(
            "{:<12} {:<16} {:>14} {:>16}",
            "ranges", "bias correction", "int8 later %", "mean |diff| st"
        );
        for t in &q.tried {
            let kept = if *t == q.kept { "  <- kept" } else { "" };
            let corrected = if t.bias_corrected { "yes" } else { "no" };
            println!(
                "{:<12} {:<16} {:>14.3} {:>16.4}{kept}",
                format!("{:?}", t.method),
                corrected,
                t.later,
                t.mean_diff
            );
        }
        let c = &q.offset_cost;
        println!(
            "head table lowered by {}/8 steps: int8 later than float on {:.3}% of calibration cells (target {max_later_percent}%, {:.3}% without)",
            q.head_offset, c.later.1, c.later.0
        );
        println!(
            "{:<14} {:>7} {:>7} {:>7} {:>7} {:>7}",
            "calibration", "MR %", "Aggr", "UR0.3", "UR0.5", "UR0.7"
        );
        for (name, r) in [("float", c.float), ("int8, no offset", c.plain), ("int8", c.offset)] {
            println!(
                "{name:<14} {:>7.3} {:>7.3} {:>7.1} {:>7.1} {:>7.1}",
                r.mr, r.aggressiveness, r.ur_03, r.ur_05, r.ur_07
            );
        }
        println!(
            "the offset costs {:+.3} aggressiveness and moves MR by {:+.3} points",
            c.offset.aggressiveness - c.plain.aggressiveness,
            c.offset.mr - c.plain.mr
        );
        println!("{:<8} {:>12} {:>6} {:>10}", "layer", "scale", "zp", "SQNR dB");
        for l in &q.layers {
            let (scale, zp) = l.output.map_or((String::from("-"), String::from("-")), |p| {
                (format!("{:.6}", p.scale), p.zero_point.to_string())
            });
            let sqnr = l.sqnr_db.map_or(String::from("-"), |v| format!("{v:.1}"));
            println!("{:<8} {:>12} {:>6} {:>10}", l.name, scale, zp, sqnr);
        }
        println!("wrote {} ({} bytes)", out.display(), q.blob.len());
        Ok(())
    }
}
