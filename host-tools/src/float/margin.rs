//! `eomap margin`: a safety margin calibrated on held-out data.
//!
//! The paper's losses set one trade-off between being late (MR) and being
//! early (aggressiveness). A user who needs a lower MR than training gave
//! can buy it with aggressiveness: this lowers the head's bias, which makes
//! every prediction earlier where the sigmoid is not saturated, by the
//! smallest amount (bisected to 1/1000 of a logit) for which the float
//! model's MR on a calibration set is at most the target. The calibration
//! set must not be the set the result is reported on.

use crate::data::shard;
use crate::eval::metrics::Row;
use crate::float::model::FloatModel;
use crate::float::train::evaluate_float;
use anyhow::{bail, Context, Result};
use eomap::arch::{LayerKind, LAYERS};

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
    let head = LAYERS
        .iter()
        .position(|l| l.kind == LayerKind::Head)
        .context("no head")?;
    let (_, bias) = model.params[head].as_ref().context("head without parameters")?;
    // A copy: `Var::set` writes into the variable's storage, which a clone shares.
    let original = bias.as_tensor().copy()?;
    let row_at = |shift: f64| -> Result<Row> {
        bias.set(&(&original - shift)?)?;
        Ok(evaluate_float(model, data, 32)?.row())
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
