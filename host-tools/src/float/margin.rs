//! `eomap margin`: a safety margin calibrated on held-out data.
//!
//! The paper's losses set one trade-off between being late (MR) and being
//! early (aggressiveness). A user who needs a lower MR than training gave
//! can buy it with aggressiveness: this lowers the head's bias, which makes
//! every prediction earlier where the sigmoid is not saturated, by the
//! smallest amount (bisected to 1/1000 of a logit) for which the float
//! model's MR on a calibration set is at most the target. The calibration
//! set must not be the set the result is reported on.

use crate::eval::metrics::Row;
use crate::float::model::{read_metadata, FloatModel};
use crate::data::shard;
use crate::float::train::evaluate_float;
use anyhow::{bail, Context, Result};
use candle_core::Device;
use eomap::arch::{LayerKind, LAYERS};
use std::path::Path;

/// The largest head-bias shift tried, in logits.
pub const MAX_SHIFT: f64 = 8.0;

/// What the margin did.
#[derive(Clone, Copy, Debug)]
pub struct Margin {
    /// Logits taken off the head's bias.
    pub shift: f64,
    /// Calibration metrics before.
    pub before: Row,
    /// Calibration metrics after.
    pub after: Row,
}

/// Lowers `model`'s head bias until its MR on `data` is at most `max_mr` %.
pub fn calibrate(model: &FloatModel, data: &shard::Shard, max_mr: f64) -> Result<Margin> {
    if data.is_empty() {
        bail!("the calibration set is empty");
    }
    let dev = Device::Cpu;
    let head = LAYERS
        .iter()
        .position(|l| l.kind == LayerKind::Head)
        .context("no head")?;
    let (_, bias) = model.params[head].as_ref().context("head without parameters")?;
    // A copy: `Var::set` writes into the variable's storage, which a clone shares.
    let original = bias.as_tensor().copy()?;
    let row_at = |shift: f64| -> Result<Row> {
        bias.set(&(&original - shift)?)?;
        Ok(evaluate_float(model, data, &dev, 32)?.row())
    };
    let before = row_at(0.0)?;
    let (mut lo, mut hi) = (0.0, MAX_SHIFT);
    if before.mr <= max_mr {
        hi = 0.0;
    } else if row_at(MAX_SHIFT)?.mr > max_mr {
        bias.set(&original)?;
        bail!("MR {max_mr}% is out of reach: a shift of {MAX_SHIFT} logits is not enough");
    }
    while hi - lo > 1e-3 {
        let mid = 0.5 * (lo + hi);
        if row_at(mid)?.mr <= max_mr {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    let after = row_at(hi)?;
    Ok(Margin {
        shift: hi,
        before,
        after,
    })
}

/// `eomap margin`: reads weights, calibrates, writes the shifted weights.
pub fn run(weights: &Path, calib: &Path, max_mr: f64, out: &Path) -> Result<()> {
    if !(0.0..=100.0).contains(&max_mr) {
        bail!("--max-mr must be a share in 0..=100 %, not {max_mr}");
    }
    let mut pending = crate::io::PendingFile::create(out)?;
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
