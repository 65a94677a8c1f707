//! `eomap margin`: an operating point calibrated on held-out data.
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

/// What the margin aims at on the calibration set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Target {
    /// The least aggressive map with MR at most this, %: the head's bias lowered
    /// by the smallest shift that reaches it (none if already there).
    MaxMr(f64),
    /// The lowest MR at aggressiveness at most this: the largest shift
    /// (negative: the bias raised, the map later) that keeps within it.
    MaxAggressiveness(f64),
}

/// Shifts `model`'s head bias to meet `target` on `data` (bisected to
/// 1/1000 of a logit). MR falls and aggressiveness rises as the shift
/// grows, so one bisection serves both targets.
pub fn calibrate(model: &FloatModel, data: &shard::Shard, target: Target) -> Result<Margin> {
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
    // `ok(row)` holds at large shifts for an MR target and at small ones for an
    // aggressiveness target; bisect for the boundary nearest the unshifted model.
    let shift = match target {
        Target::MaxMr(max_mr) => {
            let ok = |r: &Row| r.mr <= max_mr;
            let (mut lo, mut hi) = (0.0, MAX_SHIFT);
            if ok(&before) {
                hi = 0.0;
            } else if !ok(&row_at(MAX_SHIFT)?) {
                bias.set(&original)?;
                bail!("MR {max_mr}% is out of reach: a shift of {MAX_SHIFT} logits is not enough");
            }
            while hi - lo > 1e-3 {
                let mid = 0.5 * (lo + hi);
                if ok(&row_at(mid)?) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            hi
        }
        Target::MaxAggressiveness(max) => {
            let ok = |r: &Row| r.aggressiveness <= max;
            let (mut lo, mut hi) = (-MAX_SHIFT, MAX_SHIFT);
            if !ok(&row_at(lo)?) {
                bias.set(&original)?;
                bail!("aggressiveness {max} is out of reach: raising the bias by {MAX_SHIFT} logits is not enough");
            }
            if ok(&row_at(hi)?) {
                lo = hi;
            }
            while hi - lo > 1e-3 {
                let mid = 0.5 * (lo + hi);
                if ok(&row_at(mid)?) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            lo
        }
    };
    let after = row_at(shift)?;
    Ok(Margin { shift, before, after })
}
