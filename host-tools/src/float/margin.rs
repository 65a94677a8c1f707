//! `eomap margin`: an operating point calibrated on held-out data.
//!
//! The paper's losses set one trade-off between being late (MR) and being
//! early (aggressiveness). A user who needs a lower MR than training gave
//! can buy it with aggressiveness: this lowers the head's bias, which makes
//! every prediction earlier where the sigmoid is not saturated, by the
//! smallest amount (bisected to 1/1000 of a logit) for which the float
//! model's MR on a calibration set is at most the target. The calibration
//! set must not be the set the result is reported on.
//!
//! A distributional head (`eomap train --head cdf`) has no bias to shift:
//! its map is a decision at a trade-off λ, and the margin moves λ instead,
//! recorded in the weights' metadata.

use crate::data::shard;
use crate::eval::metrics::{Metrics, Row};
use crate::float::model::{FloatModel, HeadKind};
use crate::float::train::evaluate_float;
use anyhow::{bail, Context, Result};
use eomap::arch::{LayerKind, LAYERS};

/// The largest move tried either way: logits off a map head's bias, or
/// `ln` of the factor a distributional head's trade-off is divided by.
pub const MAX_SHIFT: f64 = 8.0;

/// What the margin did.
#[derive(Clone, Copy, Debug)]
pub struct Margin {
    /// How far the map moved earlier (negative: later). A map head: logits
    /// taken off its bias. A distributional head: `ln(old λ / new λ)`.
    pub shift: f64,
    /// A distributional head's new trade-off ([`HeadKind::Cdf`]'s `lambda`),
    /// which the caller records in the weights' metadata; `None` for a map head,
    /// whose bias the calibration left shifted.
    pub lambda: Option<f64>,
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

/// Moves `model`'s map to meet `target` on `data`. A map head's bias is
/// lowered (bisected to 1/1000 of a logit) and left so; a distributional
/// head's trade-off is divided by `e^shift` (bisected to 1/100 of `ln λ`)
/// and returned in [`Margin::lambda`]. MR falls and aggressiveness rises as
/// the shift grows, so one bisection serves both targets.
pub fn calibrate(model: &FloatModel, data: &shard::Shard, target: Target) -> Result<Margin> {
    if data.is_empty() {
        bail!("the calibration set is empty");
    }
    match model.head {
        HeadKind::Map => {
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
            let found = bisect(&row_at, target, 1e-3);
            let (shift, before) = match found {
                Ok(found) => found,
                Err(e) => {
                    bias.set(&original)?;
                    return Err(e);
                }
            };
            let after = row_at(shift)?;
            Ok(Margin {
                shift,
                lambda: None,
                before,
                after,
            })
        }
        HeadKind::Cdf { lambda } => {
            let row_at = |shift: f64| -> Result<Row> {
                let at = lambda * (-shift).exp();
                let (_, maps) = crate::float::tradeoff_maps(model, data, &[at])?
                    .pop()
                    .context("no maps")?;
                let mut metrics = Metrics::default();
                for (i, bits) in maps.iter().enumerate() {
                    metrics.add_sample(bits, data, i);
                }
                Ok(metrics.row())
            };
            let (shift, before) = bisect(&row_at, target, 1e-2)?;
            Ok(Margin {
                shift,
                lambda: Some(lambda * (-shift).exp()),
                before,
                after: row_at(shift)?,
            })
        }
    }
}

/// The shift nearest 0 in `-MAX_SHIFT..=MAX_SHIFT` that meets `target`
/// (an MR target only moves earlier), to within `tolerance`, and the row at 0.
fn bisect(row_at: &impl Fn(f64) -> Result<Row>, target: Target, tolerance: f64) -> Result<(f64, Row)> {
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
                bail!("MR {max_mr}% is out of reach: a shift of {MAX_SHIFT} is not enough");
            }
            while hi - lo > tolerance {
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
                bail!("aggressiveness {max} is out of reach: a shift of {MAX_SHIFT} the other way is not enough");
            }
            if ok(&row_at(hi)?) {
                lo = hi;
            }
            while hi - lo > tolerance {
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
    Ok((shift, before))
}
