//! The training curve: one row per checkpoint and per epoch, kept typed in
//! memory, written as CSV beside the weights (and inside every checkpoint,
//! so a resumed run neither loses nor repeats a row) and drawn as a PNG.

use crate::eval::metrics::Row;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// The CSV header.
pub const HEADER: &str = "epoch,step,loss,l_rec,l_h,l_s,l_u,val_mr,val_ur_0.3,val_ur_0.5,val_ur_0.7,val_aggressiveness";

/// Mean loss and terms `[L, L_rec, L_h, L_s, L_u]` over some steps.
pub type LossMeans = [f64; 5];

/// Validation figures of a row: MR, UR0.3, UR0.5, UR0.7, aggressiveness.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Validation {
    /// MR, %.
    pub mr: f64,
    /// UR at α 0.3, 0.5, 0.7, %.
    pub ur: [f64; 3],
    /// Aggressiveness, steps.
    pub aggressiveness: f64,
}

impl From<&Row> for Validation {
    fn from(r: &Row) -> Self {
        Self {
            mr: r.mr,
            ur: [r.ur_03, r.ur_05, r.ur_07],
            aggressiveness: r.aggressiveness,
        }
    }
}

/// One row: where in the run, the losses since the previous row (none if
/// no step was taken), and validation if it was measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CurveRow {
    /// Epoch, 1-based (in progress for a row inside an epoch).
    pub epoch: usize,
    /// Steps so far.
    pub step: usize,
    /// Mean losses since the previous row.
    pub loss: Option<LossMeans>,
    /// Validation after this step.
    pub validation: Option<Validation>,
}

/// The whole curve.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Curve {
    /// Rows in order.
    pub rows: Vec<CurveRow>,
}

impl Curve {
    /// Adds a row; `sums` over `counted` steps become their means.
    pub fn push(
        &mut self,
        epoch: usize,
        step: usize,
        sums: &LossMeans,
        counted: usize,
        validation: Option<Validation>,
    ) {
        let loss = (counted > 0).then(|| sums.map(|v| v / counted as f64));
        self.rows.push(CurveRow {
            epoch,
            step,
            loss,
            validation,
        });
    }

    /// The CSV text, header first.
    pub fn to_csv(&self) -> String {
        let mut s = format!("{HEADER}\n");
        for r in &self.rows {
            s += &format!("{},{}", r.epoch, r.step);
            match r.loss {
                Some(m) => s += &format!(",{:.5},{:.5},{:.6},{:.5},{:.7}", m[0], m[1], m[2], m[3], m[4]),
                None => s += ",,,,,",
            }
            match r.validation {
                Some(v) => {
                    s += &format!(
                        ",{:.4},{:.2},{:.2},{:.2},{:.3}",
                        v.mr, v.ur[0], v.ur[1], v.ur[2], v.aggressiveness
                    )
                }
                None => s += ",,,,,",
            }
            s.push('\n');
        }
        s
    }

    /// A curve read back from [`Self::to_csv`]'s text (as a checkpoint keeps it).
    pub fn from_csv(text: &str) -> Result<Self> {
        let mut lines = text.lines();
        if lines.next() != Some(HEADER) {
            bail!("the training curve does not start with its header");
        }
        let mut rows = Vec::new();
        for (n, line) in lines.enumerate() {
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != 12 {
                bail!("training curve row {}: {} fields, not 12", n + 1, fields.len());
            }
            let num = |k: usize| -> Result<Option<f64>> {
                match fields[k] {
                    "" => Ok(None),
                    v => Ok(Some(
                        v.parse()
                            .with_context(|| format!("training curve row {}: `{v}`", n + 1))?,
                    )),
                }
            };
            let all = |ks: std::ops::Range<usize>| -> Result<Option<Vec<f64>>> {
                ks.map(num).collect::<Result<Option<Vec<f64>>>>()
            };
            rows.push(CurveRow {
                epoch: fields[0]
                    .parse()
                    .with_context(|| format!("training curve row {}", n + 1))?,
                step: fields[1]
                    .parse()
                    .with_context(|| format!("training curve row {}", n + 1))?,
                loss: all(2..7)?.map(|v| [v[0], v[1], v[2], v[3], v[4]]),
                validation: all(7..12)?.map(|v| Validation {
                    mr: v[0],
                    ur: [v[1], v[2], v[3]],
                    aggressiveness: v[4],
                }),
            });
        }
        Ok(Self { rows })
    }

    /// Draws the loss (left) and validation MR (right) against the step.
    pub fn plot(&self, path: &Path) -> Result<()> {
        let at = |r: &CurveRow| r.step as f64;
        let loss: Vec<(f64, f64)> = self.rows.iter().filter_map(|r| Some((at(r), r.loss?[0]))).collect();
        let mr: Vec<(f64, f64)> = self
            .rows
            .iter()
            .filter_map(|r| Some((at(r), r.validation?.mr)))
            .collect();
        plot_panels(&[("loss", &loss), ("validation MR %", &mr)], path)
    }
}

/// Draws each series of `(step, value)` in a panel of its own, side by side.
fn plot_panels(series: &[(&str, &[(f64, f64)])], path: &Path) -> Result<()> {
    use crate::render::chart::{self, Chart, Series};
    let charts: Vec<Chart> = series
        .iter()
        .map(|(label, values)| {
            let points: Vec<(f64, f64)> = values.iter().copied().filter(|(_, v)| v.is_finite()).collect();
            let last = points.iter().map(|p| p.0).fold(1.0f64, f64::max);
            let (lo, hi) = points
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &(_, v)| {
                    (a.min(v), b.max(v))
                });
            let (lo, hi) = if lo <= hi { (lo, hi) } else { (0.0, 1.0) };
            let pad = ((hi - lo) * 0.05).max(1e-9);
            Chart {
                title: label.to_string(),
                x_label: "step".into(),
                y_label: label.to_string(),
                x_range: 0.0..last,
                y_range: (lo - pad)..(hi + pad),
                log_y: false,
                series: vec![Series {
                    label: String::new(),
                    points,
                    marked: None,
                }],
            }
        })
        .collect();
    chart::png(&charts, (640, 320))?.save(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_curve_survives_its_csv() {
        let mut c = Curve::default();
        c.push(1, 200, &[2.0, 4.0, 6.0, -8.0, 10.0], 2, None);
        c.push(1, 250, &[0.0; 5], 0, None);
        let v = Validation {
            mr: 1.25,
            ur: [99.0, 97.5, 93.25],
            aggressiveness: 7.5,
        };
        c.push(2, 400, &[1.0; 5], 1, Some(v));
        let back = Curve::from_csv(&c.to_csv()).unwrap();
        assert_eq!(back, c);
        assert!(Curve::from_csv("epoch,step\n").is_err());
    }
}
