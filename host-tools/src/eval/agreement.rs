//! How far the int8 kernel's maps are from the float model's, cell by
//! cell: the one measure `quantize` optimises and `eval` / `check` report
//! and hold to [`Tolerances`].
//!
//! Counted over **decided** cells only: those the raster does not already
//! show occupied ([`eomap::Raster::known_occupied`]), where both maps are 0
//! by construction and agree trivially (about 70 % of all cells).

use crate::data::shard::Shard;
use crate::eval::metrics::Row;
use eomap::geometry::CELLS;
use serde::{Deserialize, Serialize};

/// Codes a map difference can span: `U5F3` values 0..=240.
const CODES: usize = 241;

/// Cell-level agreement of int8 with float maps (U5F3 codes, 8 per step):
/// a histogram of `int8 − float` over decided cells.
#[derive(Clone, Debug, PartialEq)]
pub struct Agreement {
    /// `histogram[d + 240]` = cells where int8 − float = d codes.
    histogram: Vec<u64>,
}

impl Default for Agreement {
    fn default() -> Self {
        Self {
            histogram: vec![0; 2 * CODES - 1],
        }
    }
}

impl Agreement {
    /// Adds one sample's maps, counting the cells where `decided` holds;
    /// returns how many of them int8 puts later than float.
    pub fn add(&mut self, float: &[u8], int8: &[u8], decided: &[bool]) -> u64 {
        let mut later = 0;
        for ((&f, &q), _) in float.iter().zip(int8).zip(decided).filter(|(_, &d)| d) {
            let d = q as i64 - f as i64;
            later += u64::from(d > 0);
            if let Some(n) = self.histogram.get_mut((d + CODES as i64 - 1) as usize) {
                *n += 1;
            }
        }
        later
    }

    /// The agreement of sample-by-sample maps over the first samples of `data`.
    pub fn of(float: &[Vec<u8>], int8: &[Vec<u8>], data: &Shard) -> Self {
        let mut a = Self::default();
        for (i, (f, q)) in float.iter().zip(int8).enumerate() {
            a.add(f, q, &data.decided(i));
        }
        a
    }

    /// Decided cells counted.
    pub fn cells(&self) -> u64 {
        self.histogram.iter().sum()
    }

    fn share(&self, pick: impl Fn(i64) -> bool) -> f64 {
        let n: u64 = self
            .histogram
            .iter()
            .enumerate()
            .filter(|&(i, _)| pick(i as i64 - (CODES as i64 - 1)))
            .map(|(_, &n)| n)
            .sum();
        100.0 * n as f64 / self.cells().max(1) as f64
    }

    /// Share of decided cells where |int8 − float| ≤ `codes`, %.
    pub fn within_percent(&self, codes: i64) -> f64 {
        self.share(|d| d.abs() <= codes)
    }

    /// Share of decided cells where int8 is later than float by more than `codes`, %.
    pub fn later_by_more_than_percent(&self, codes: i64) -> f64 {
        self.share(|d| d > codes)
    }

    /// Share of decided cells where int8 is later than float, %.
    pub fn later_percent(&self) -> f64 {
        self.later_by_more_than_percent(0)
    }

    /// Mean int8 − float, steps (negative: int8 earlier).
    pub fn mean_signed_steps(&self) -> f64 {
        self.moment(|d| d as f64)
    }

    /// Mean |int8 − float|, steps.
    pub fn mean_diff_steps(&self) -> f64 {
        self.moment(|d| d.abs() as f64)
    }

    fn moment(&self, f: impl Fn(i64) -> f64) -> f64 {
        let sum: f64 = self
            .histogram
            .iter()
            .enumerate()
            .map(|(i, &n)| n as f64 * f(i as i64 - (CODES as i64 - 1)))
            .sum();
        sum / 8.0 / self.cells().max(1) as f64
    }

    /// The most any decided cell is later than float (int8 − float), codes; 0 if none is.
    pub fn most_later_codes(&self) -> i64 {
        self.histogram
            .iter()
            .enumerate()
            .filter(|&(_, &n)| n > 0)
            .map(|(i, _)| i as i64 - (CODES as i64 - 1))
            .max()
            .unwrap_or(0)
            .max(0)
    }

    /// Largest |int8 − float|, codes.
    pub fn max_diff_codes(&self) -> i64 {
        self.histogram
            .iter()
            .enumerate()
            .filter(|&(_, &n)| n > 0)
            .map(|(i, _)| (i as i64 - (CODES as i64 - 1)).abs())
            .max()
            .unwrap_or(0)
    }

    /// The cell-level lines `eval` and `check` print.
    pub fn describe(&self) -> String {
        format!(
            "cells (decided: {}): within 0/1/2/4 codes {:.2}/{:.2}/{:.2}/{:.2}%; int8 later by >0 codes {:.3}%, \
             by >1 code {:.4}%, at most {} codes; mean {:+.4} steps, mean |diff| {:.4} steps, max {} codes",
            self.cells(),
            self.within_percent(0),
            self.within_percent(1),
            self.within_percent(2),
            self.within_percent(4),
            self.later_percent(),
            self.later_by_more_than_percent(1),
            self.most_later_codes(),
            self.mean_signed_steps(),
            self.mean_diff_steps(),
            self.max_diff_codes()
        )
    }
}

/// Tolerances of `eomap check` (the defaults are its flags' defaults).
#[derive(Clone, Copy, Debug)]
pub struct Tolerances {
    /// Largest |MR(int8) - MR(float)|, percentage points.
    pub max_dmr: f64,
    /// Largest |UR_α(int8) - UR_α(float)|, points, for each α.
    pub max_dur: f64,
    /// Largest share of decided cells where int8 is later than float by
    /// more than one code, %.
    pub max_later: f64,
    /// `(codes, share)`: |int8 − float| at most `codes` on at least `share` %
    /// of decided cells.
    pub cells_within: (i64, f64),
    /// The most any decided cell may be later than float, codes (`None`: no bar).
    pub max_later_codes: Option<i64>,
}

/// The bar the quantized kernel is held to (issue #11): the metrics within
/// 0.05 MR points and 0.5 UR points, the map within one code of float on
/// 99 % of decided cells, later by more than one code on at most 0.01 %.
/// The map-head blob (`weights/map-head/`, 12-bit activations) meets it;
/// an int8-activation blob of that network does not (`docs/log/2026-12-22-model-card.md`).
impl Default for Tolerances {
    fn default() -> Self {
        Self {
            max_dmr: 0.05,
            max_dur: 0.5,
            max_later: 0.01,
            cells_within: (1, 99.0),
            max_later_codes: None,
        }
    }
}

impl Tolerances {
    /// The bar for a blob with `head`. A distributional head's map is a
    /// decision in whole steps (8 codes), and "one code" means "the same
    /// step". Its tie margin (`crate::quantize::tie`) leans near ties early, so
    /// the bar is issue #38's: later than float on at most 0.01 % of decided
    /// cells and no cell by more than one step
    /// ([`DISTRIBUTION_MAX_LATER_CODES`]), the metric bars as for the map
    /// head, and the same step on [`SAME_STEP_PERCENT`] %: the lean moves
    /// cells earlier, and that is what it costs. With 16-bit activations
    /// and the interpolated table the shipped blob meets the cell-level bars
    /// on every set read, and the metric bars on all but CommonRoad's report
    /// part (its ΔUR0.5; `docs/log/2026-12-24-agreement.md`); 13-bit blobs
    /// with a `Q16` table did not (95 % same step was the bar then).
    pub fn for_head(head: eomap::arch::HeadKind) -> Self {
        match head {
            eomap::arch::HeadKind::Map => Self::default(),
            eomap::arch::HeadKind::Distribution => Self {
                max_later: DISTRIBUTION_MAX_LATER_PERCENT,
                cells_within: (1, SAME_STEP_PERCENT),
                max_later_codes: Some(DISTRIBUTION_MAX_LATER_CODES),
                ..Self::default()
            },
        }
    }
}

/// `eomap check`'s default largest share (%) of decided cells on which a
/// distributional blob is later than float.
pub const DISTRIBUTION_MAX_LATER_PERCENT: f64 = 0.01;
/// `eomap check`'s default most codes any decided cell of a distributional
/// blob may be later than float: one step.
pub const DISTRIBUTION_MAX_LATER_CODES: i64 = 8;

/// `eomap check`'s default least share (%) of decided cells on which a
/// distributional blob takes float's step.
pub const SAME_STEP_PERCENT: f64 = 98.0;

/// The bars as `eomap check`'s flags give them: each `None` takes the
/// default for the blob's head ([`Tolerances::for_head`]), resolved where
/// the blob is already parsed.
#[derive(Clone, Copy, Debug, Default)]
pub struct ToleranceFlags {
    /// [`Tolerances::max_dmr`].
    pub max_dmr: Option<f64>,
    /// [`Tolerances::max_dur`].
    pub max_dur: Option<f64>,
    /// [`Tolerances::max_later`].
    pub max_later: Option<f64>,
    /// The codes of [`Tolerances::cells_within`].
    pub max_cell_off: Option<i64>,
    /// The share of [`Tolerances::cells_within`].
    pub min_cells_within: Option<f64>,
    /// [`Tolerances::max_later_codes`].
    pub max_later_codes: Option<i64>,
}

impl ToleranceFlags {
    /// The tolerances for a blob with `head`: the flags given, the head's defaults for the rest.
    pub fn for_head(&self, head: eomap::arch::HeadKind) -> Tolerances {
        let default = Tolerances::for_head(head);
        Tolerances {
            max_dmr: self.max_dmr.unwrap_or(default.max_dmr),
            max_dur: self.max_dur.unwrap_or(default.max_dur),
            max_later: self.max_later.unwrap_or(default.max_later),
            cells_within: (
                self.max_cell_off.unwrap_or(default.cells_within.0),
                self.min_cells_within.unwrap_or(default.cells_within.1),
            ),
            max_later_codes: self.max_later_codes.or(default.max_later_codes),
        }
    }
}

/// How int8 differs from float on a set, as `eval --json` and `check
/// --json` write it (`int8 − float` throughout; shares in % of decided cells).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Decided cells counted.
    pub cells: u64,
    /// MR, percentage points.
    pub d_mr: f64,
    /// UR at α = 0.3, 0.5, 0.7, points.
    pub d_ur: [f64; 3],
    /// Aggressiveness.
    pub d_aggressiveness: f64,
    /// Cells within 0, 1, 2 and 4 codes.
    pub within_codes_percent: [f64; 4],
    /// Cells later by more than 0 codes.
    pub later_percent: f64,
    /// Cells later by more than one code.
    pub later_by_more_than_one_code_percent: f64,
    /// The most codes any cell is later.
    pub most_later_codes: i64,
    /// Whether the tolerances held (`None`: none were asked for).
    pub passed: Option<bool>,
}

/// Prints how int8 differs from float; `passed` is `Some(false)` when outside `tol`.
pub fn report(data: &Shard, float: (&Row, &[u8]), int8: (&Row, &[u8]), tol: Option<Tolerances>) -> Summary {
    let (a, b) = (float.0, int8.0);
    let d = [b.mr - a.mr, b.ur_03 - a.ur_03, b.ur_05 - a.ur_05, b.ur_07 - a.ur_07];
    println!(
        "int8 - float: MR {:+.3} points, UR0.3 {:+.2}, UR0.5 {:+.2}, UR0.7 {:+.2}, aggressiveness {:+.3}",
        d[0],
        d[1],
        d[2],
        d[3],
        b.aggressiveness - a.aggressiveness
    );
    let mut cells = Agreement::default();
    let mut worst: Vec<(u64, usize)> = float
        .1
        .chunks(CELLS)
        .zip(int8.1.chunks(CELLS))
        .enumerate()
        .map(|(i, (f, q))| (cells.add(f, q, &data.decided(i)), i))
        .collect();
    println!("{}", cells.describe());
    worst.sort_by(|x, y| y.cmp(x));
    println!("worst samples (cells where int8 is later than float):");
    for (n, i) in worst.iter().take(5) {
        println!("  {n:>5}  {}", data.ids[*i]);
    }
    let mut summary = Summary {
        cells: cells.cells(),
        d_mr: d[0],
        d_ur: [d[1], d[2], d[3]],
        d_aggressiveness: b.aggressiveness - a.aggressiveness,
        within_codes_percent: [0, 1, 2, 4].map(|c| cells.within_percent(c)),
        later_percent: cells.later_percent(),
        later_by_more_than_one_code_percent: cells.later_by_more_than_percent(1),
        most_later_codes: cells.most_later_codes(),
        passed: None,
    };
    let Some(tol) = tol else { return summary };
    let mut held = vec![
        format!("|dMR| <= {} points", tol.max_dmr),
        format!("|dUR| <= {} points", tol.max_dur),
    ];
    let mut ok = d[0].abs() <= tol.max_dmr && d[1..].iter().all(|x| x.abs() <= tol.max_dur);
    ok &= cells.later_by_more_than_percent(1) <= tol.max_later;
    held.push(format!(
        "int8 later by more than one code on <= {}% of decided cells",
        tol.max_later
    ));
    let (codes, share) = tol.cells_within;
    ok &= cells.within_percent(codes) >= share;
    held.push(format!("within {codes} code(s) on >= {share}% of decided cells"));
    if let Some(most) = tol.max_later_codes {
        ok &= cells.most_later_codes() <= most;
        held.push(format!("no cell later by more than {most} code(s)"));
    }
    println!("{}: {}", if ok { "PASS" } else { "FAIL" }, held.join(", "));
    summary.passed = Some(ok);
    summary
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_figures_count_decided_cells_only() {
        let mut a = Agreement::default();
        let decided = [true, true, true, true, false];
        assert_eq!(a.add(&[8, 16, 0, 240, 0], &[9, 8, 0, 240, 200], &decided), 1);
        assert_eq!(a.add(&[1, 1, 1, 1, 1], &[1, 1, 1, 9, 1], &decided), 1);
        assert_eq!(a.cells(), 8);
        assert_eq!(a.later_percent(), 100.0 * 2.0 / 8.0);
        assert_eq!(a.later_by_more_than_percent(1), 100.0 / 8.0);
        assert_eq!(a.within_percent(0), 100.0 * 5.0 / 8.0);
        assert_eq!(a.within_percent(1), 100.0 * 6.0 / 8.0);
        assert_eq!(a.mean_diff_steps(), (1.0 + 8.0 + 8.0) / 8.0 / 8.0);
        assert_eq!(a.mean_signed_steps(), (1.0 - 8.0 + 8.0) / 8.0 / 8.0);
        assert_eq!(a.max_diff_codes(), 8);
    }
}
