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
use crate::eval::metrics::Row;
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
            let rows_at = |shifts: &[f64]| crate::float::head_bias_rows(model, data, shifts);
            let (shift, before) = bisect(&rows_at, target, 1e-3)?;
            // The bias is set once, and the row after read again from the model
            // as it will be written (the bisection lowered the logit, not the bias).
            bias.set(&(&original - shift)?)?;
            let after = evaluate_float(model, data, 32)?.row();
            Ok(Margin {
                shift,
                lambda: None,
                before,
                after,
            })
        }
        HeadKind::Cdf { lambda } => {
            let at = |shift: f64| lambda * (-shift).exp();
            let rows_at = |shifts: &[f64]| {
                let lambdas: Vec<f64> = shifts.iter().map(|&s| at(s)).collect();
                crate::float::tradeoff_rows(model, data, &lambdas)
            };
            let mut rows = Rows::new(&rows_at);
            let (shift, before) = bisect_with(&mut rows, target, 1e-2)?;
            Ok(Margin {
                shift,
                lambda: Some(at(shift)),
                before,
                after: rows.get(shift)?,
            })
        }
    }
}

/// Steps of the bisection whose candidates one pass over the data reads:
/// the `2^LEVELS_PER_PASS − 1` midpoints the next steps could visit, all at
/// once, so a pass (a forward pass of every sample) serves five steps
/// instead of one. The steps and their answer are the one-at-a-time
/// bisection's: each midpoint is computed by the same arithmetic.
pub const LEVELS_PER_PASS: u32 = 5;

/// The calibration rows read so far, by shift, and the batch reader behind them.
struct Rows<'a, F> {
    read: &'a F,
    known: Vec<(f64, Row)>,
    passes: usize,
}

impl<'a, F: Fn(&[f64]) -> Result<Vec<Row>>> Rows<'a, F> {
    fn new(read: &'a F) -> Self {
        Self {
            read,
            known: Vec::new(),
            passes: 0,
        }
    }

    /// Reads every shift of `shifts` not read yet, in one pass.
    fn prefetch(&mut self, shifts: &[f64]) -> Result<()> {
        let fresh: Vec<f64> = shifts.iter().copied().filter(|&s| self.lookup(s).is_none()).collect();
        if fresh.is_empty() {
            return Ok(());
        }
        let rows = (self.read)(&fresh)?;
        if rows.len() != fresh.len() {
            bail!("{} rows for {} shifts", rows.len(), fresh.len());
        }
        self.passes += 1;
        self.known.extend(fresh.into_iter().zip(rows));
        Ok(())
    }

    fn lookup(&self, shift: f64) -> Option<Row> {
        self.known
            .iter()
            .find(|(s, _)| s.to_bits() == shift.to_bits())
            .map(|(_, r)| *r)
    }

    /// The row at `shift`, read now if it was not.
    fn get(&mut self, shift: f64) -> Result<Row> {
        self.prefetch(&[shift])?;
        self.lookup(shift).context("a row read is missing")
    }

    /// The row at the midpoint of `(lo, hi)`; on a miss, that midpoint and
    /// every one the next [`LEVELS_PER_PASS`] − 1 steps could visit are read together.
    fn midpoint(&mut self, lo: f64, hi: f64, tolerance: f64) -> Result<(f64, Row)> {
        let mid = 0.5 * (lo + hi);
        if self.lookup(mid).is_none() {
            let mut ahead = Vec::new();
            midpoints(lo, hi, tolerance, LEVELS_PER_PASS, &mut ahead);
            self.prefetch(&ahead)?;
        }
        Ok((mid, self.get(mid)?))
    }
}

/// The midpoints `levels` steps of bisecting `(lo, hi)` down to
/// `tolerance` could visit, computed as the bisection computes them.
fn midpoints(lo: f64, hi: f64, tolerance: f64, levels: u32, out: &mut Vec<f64>) {
    if levels == 0 || hi - lo <= tolerance {
        return;
    }
    let mid = 0.5 * (lo + hi);
    out.push(mid);
    midpoints(lo, mid, tolerance, levels - 1, out);
    midpoints(mid, hi, tolerance, levels - 1, out);
}

/// The shift nearest 0 in `-MAX_SHIFT..=MAX_SHIFT` that meets `target`
/// (an MR target only moves earlier), to within `tolerance`, and the row at
/// 0; `rows_at` reads the calibration rows of many shifts in one pass.
fn bisect(rows_at: &impl Fn(&[f64]) -> Result<Vec<Row>>, target: Target, tolerance: f64) -> Result<(f64, Row)> {
    bisect_with(&mut Rows::new(rows_at), target, tolerance)
}

fn bisect_with<F: Fn(&[f64]) -> Result<Vec<Row>>>(
    rows: &mut Rows<'_, F>,
    target: Target,
    tolerance: f64,
) -> Result<(f64, Row)> {
    // The ends and 0 in one pass.
    rows.prefetch(&[0.0, -MAX_SHIFT, MAX_SHIFT])?;
    let before = rows.get(0.0)?;
    // `ok(row)` holds at large shifts for an MR target and at small ones for an
    // aggressiveness target; bisect for the boundary nearest the unshifted model.
    let shift = match target {
        Target::MaxMr(max_mr) => {
            let ok = |r: &Row| r.mr <= max_mr;
            let (mut lo, mut hi) = (0.0, MAX_SHIFT);
            if ok(&before) {
                hi = 0.0;
            } else if !ok(&rows.get(MAX_SHIFT)?) {
                bail!("MR {max_mr}% is out of reach: a shift of {MAX_SHIFT} is not enough");
            }
            while hi - lo > tolerance {
                let (mid, row) = rows.midpoint(lo, hi, tolerance)?;
                if ok(&row) {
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
            if !ok(&rows.get(lo)?) {
                bail!("aggressiveness {max} is out of reach: a shift of {MAX_SHIFT} the other way is not enough");
            }
            if ok(&rows.get(hi)?) {
                lo = hi;
            }
            while hi - lo > tolerance {
                let (mid, row) = rows.midpoint(lo, hi, tolerance)?;
                if ok(&row) {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A monotone curve: MR falls and aggressiveness rises with the shift.
    fn curve(shift: f64) -> Row {
        Row::of(5.0 * (-shift).exp(), 2.0 + shift + MAX_SHIFT)
    }

    /// The one-step-at-a-time bisection, as `eomap margin` ran before
    /// the passes read several steps at once.
    fn one_at_a_time(target: Target, tolerance: f64) -> f64 {
        let before = curve(0.0);
        match target {
            Target::MaxMr(max) => {
                let (mut lo, mut hi) = (0.0, MAX_SHIFT);
                if before.mr <= max {
                    hi = 0.0;
                }
                while hi - lo > tolerance {
                    let mid = 0.5 * (lo + hi);
                    if curve(mid).mr <= max {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                hi
            }
            Target::MaxAggressiveness(max) => {
                let (mut lo, mut hi) = (-MAX_SHIFT, MAX_SHIFT);
                if curve(hi).aggressiveness <= max {
                    lo = hi;
                }
                while hi - lo > tolerance {
                    let mid = 0.5 * (lo + hi);
                    if curve(mid).aggressiveness <= max {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                lo
            }
        }
    }

    #[test]
    fn the_passes_find_the_one_step_bisections_shift_in_fewer_reads() {
        let read = |shifts: &[f64]| -> Result<Vec<Row>> { Ok(shifts.iter().map(|&s| curve(s)).collect()) };
        for target in [
            Target::MaxMr(1.0),
            Target::MaxMr(0.01),
            Target::MaxMr(9.0),
            Target::MaxAggressiveness(3.0),
            Target::MaxAggressiveness(12.86),
            Target::MaxAggressiveness(30.0),
        ] {
            for tolerance in [1e-2, 1e-3] {
                let mut rows = Rows::new(&read);
                let (shift, before) = bisect_with(&mut rows, target, tolerance).unwrap();
                assert_eq!(
                    shift.to_bits(),
                    one_at_a_time(target, tolerance).to_bits(),
                    "{target:?}"
                );
                assert_eq!(before.mr, curve(0.0).mr);
                // The ends and 0 in one pass, then at most 3 passes of 5 steps
                // (16 / 2^15 < 1e-3), where one at a time took up to 14 reads.
                assert!(rows.passes <= 4, "{target:?}: {} passes", rows.passes);
            }
        }
    }

    #[test]
    fn targets_out_of_reach_are_refused() {
        let read = |shifts: &[f64]| -> Result<Vec<Row>> { Ok(shifts.iter().map(|&s| curve(s)).collect()) };
        let err = bisect(&read, Target::MaxMr(1e-9), 1e-2).unwrap_err().to_string();
        assert!(err.contains("out of reach"), "{err}");
        let err = bisect(&read, Target::MaxAggressiveness(1.0), 1e-2)
            .unwrap_err()
            .to_string();
        assert!(err.contains("out of reach"), "{err}");
    }

    #[test]
    fn a_reader_that_loses_rows_is_an_error() {
        let read = |_: &[f64]| -> Result<Vec<Row>> { Ok(vec![Row::of(1.0, 1.0)]) };
        assert!(bisect(&read, Target::MaxMr(0.5), 1e-2).is_err());
    }
}
