//! The paper's metrics, made exact as in `DESIGN.md`.
//!
//! Predictions are `U5F3` bit patterns (8 · steps); ground truth `E` is in
//! whole steps `0 ..= T`. Over every cell of every sample:
//!
//! - **MR** = #{P > E} / #cells x 100;
//! - **MR drivable**: the same over cells the input marks drivable;
//! - **MR unseen**: the part of MR on the unseen vehicles' cells (M = 1),
//!   #{P > E, M = 1} / #cells x 100, so that MR − MR unseen is the part on
//!   the rest: where the misses are, seen traffic or unseen;
//! - **Aggressiveness** = mean over cells with E != 0 of (C - P), C = T + 1;
//! - **UR_α**: over samples whose unseen mask M has a cell,
//!   IoU = |M ∩ {0 < P < T}| / |M|, UR_α = #{IoU > α} / #samples x 100;
//! - **MSE** = mean over all cells of (P - E)².

use eomap::geometry::T;
use serde::{Deserialize, Serialize};

/// The thresholds of the unseen recall.
pub const UR_ALPHAS: [f64; 3] = [0.3, 0.5, 0.7];
/// Bit patterns per step.
const BITS_PER_STEP: u32 = 8;

/// Running sums; merge per thread, then [`Metrics::row`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Metrics {
    samples: u64,
    cells: u64,
    missed: u64,
    drivable_cells: u64,
    drivable_missed: u64,
    unseen_missed: u64,
    occupied_later_cells: u64,
    /// Sum of `T + 1 − P` in eighths of a step (`8 (T + 1) − P` in codes):
    /// integers, so the sums are exact whatever order they are added in.
    aggressiveness_eighths: u64,
    /// Sum of `(P − E)²` in codes² (64 to a step²).
    squared_error_codes: u64,
    unseen_samples: u64,
    ur_hits: [u64; 3],
}

/// One method's metrics row, as `eval --json` writes it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Missing rate, %.
    pub mr: f64,
    /// Missing rate over drivable cells, %.
    pub mr_drivable: f64,
    /// The part of `mr` on the unseen vehicles' cells, % of all cells.
    pub mr_unseen: f64,
    /// Mean of (T + 1 - P) over cells with E != 0.
    pub aggressiveness: f64,
    /// Unseen recall at IoU 0.3, %.
    #[serde(rename = "ur_0.3")]
    pub ur_03: f64,
    /// Unseen recall at IoU 0.5, %.
    #[serde(rename = "ur_0.5")]
    pub ur_05: f64,
    /// Unseen recall at IoU 0.7, %.
    #[serde(rename = "ur_0.7")]
    pub ur_07: f64,
    /// Mean squared error in steps².
    pub mse: f64,
}

#[cfg(test)]
impl Row {
    /// A row with only MR and aggressiveness set (MR on drivable cells the
    /// same), for tests of what chooses among rows.
    pub(crate) fn of(mr: f64, aggressiveness: f64) -> Self {
        Self {
            mr,
            mr_drivable: mr,
            mr_unseen: 0.0,
            aggressiveness,
            ur_03: 0.0,
            ur_05: 0.0,
            ur_07: 0.0,
            mse: 0.0,
        }
    }
}

fn percent(n: u64, d: u64) -> f64 {
    if d == 0 {
        0.0
    } else {
        100.0 * n as f64 / d as f64
    }
}

impl Metrics {
    /// Adds sample `i` of `data`, predicted as `pred_bits`.
    pub fn add_sample(&mut self, pred_bits: &[u8], data: &crate::data::shard::Shard, i: usize) {
        self.add(pred_bits, data.eom(i), data.unseen(i), &data.drivable(i));
    }

    /// Adds one sample: prediction bits, truth steps, unseen mask, drivable mask (all row-major cells).
    pub fn add(&mut self, pred_bits: &[u8], eom: &[u8], unseen: &[u8], drivable: &[bool]) {
        let horizon = T as u32 * BITS_PER_STEP;
        let mut mask = 0u64;
        let mut covered = 0u64;
        for (((&p, &e), &m), &d) in pred_bits.iter().zip(eom).zip(unseen).zip(drivable) {
            let (p, e_bits) = (p as u32, e as u32 * BITS_PER_STEP);
            let late = p > e_bits;
            self.cells += 1;
            self.missed += late as u64;
            if d {
                self.drivable_cells += 1;
                self.drivable_missed += late as u64;
            }
            if e != 0 {
                self.occupied_later_cells += 1;
                self.aggressiveness_eighths += u64::from(((T as u32 + 1) * BITS_PER_STEP).saturating_sub(p));
            }
            let error = p.abs_diff(e_bits) as u64;
            self.squared_error_codes += error * error;
            if m != 0 {
                self.unseen_missed += late as u64;
                mask += 1;
                covered += (p > 0 && p < horizon) as u64;
            }
        }
        self.samples += 1;
        if mask > 0 {
            self.unseen_samples += 1;
            let iou = covered as f64 / mask as f64;
            for (hits, alpha) in self.ur_hits.iter_mut().zip(UR_ALPHAS) {
                *hits += (iou > alpha) as u64;
            }
        }
    }

    /// Sums of two partial results.
    pub fn merge(mut self, other: &Metrics) -> Metrics {
        self.samples += other.samples;
        self.cells += other.cells;
        self.missed += other.missed;
        self.drivable_cells += other.drivable_cells;
        self.drivable_missed += other.drivable_missed;
        self.unseen_missed += other.unseen_missed;
        self.occupied_later_cells += other.occupied_later_cells;
        self.aggressiveness_eighths += other.aggressiveness_eighths;
        self.squared_error_codes += other.squared_error_codes;
        self.unseen_samples += other.unseen_samples;
        for (a, b) in self.ur_hits.iter_mut().zip(other.ur_hits) {
            *a += b;
        }
        self
    }

    /// Samples added.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Samples with at least one unseen cell.
    pub fn unseen_samples(&self) -> u64 {
        self.unseen_samples
    }

    /// The metrics.
    pub fn row(&self) -> Row {
        let ur = |i: usize| percent(self.ur_hits[i], self.unseen_samples);
        Row {
            mr: percent(self.missed, self.cells),
            mr_drivable: percent(self.drivable_missed, self.drivable_cells),
            mr_unseen: percent(self.unseen_missed, self.cells),
            aggressiveness: if self.occupied_later_cells == 0 {
                0.0
            } else {
                self.aggressiveness_eighths as f64 / BITS_PER_STEP as f64 / self.occupied_later_cells as f64
            },
            ur_03: ur(0),
            ur_05: ur(1),
            ur_07: ur(2),
            mse: if self.cells == 0 {
                0.0
            } else {
                self.squared_error_codes as f64 / (BITS_PER_STEP * BITS_PER_STEP) as f64 / self.cells as f64
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: usize = 10;

    fn run(pred: &[u8], eom: &[u8], unseen: &[u8]) -> Row {
        let mut m = Metrics::default();
        m.add(pred, eom, unseen, &[true; N]);
        m.row()
    }

    fn bits(steps: &[u8]) -> Vec<u8> {
        steps.iter().map(|s| s * 8).collect()
    }

    #[test]
    fn perfect_prediction() {
        let eom = [0, 0, 5, 10, 30, 30, 30, 2, 3, 29];
        let r = run(&bits(&eom), &eom, &[0; N]);
        assert_eq!(r.mr, 0.0);
        assert_eq!(r.mse, 0.0);
        // Cells with E != 0: 8 of them; mean of 31 - E.
        let expected = [5, 10, 30, 30, 30, 2, 3, 29]
            .iter()
            .map(|&e| 31.0 - e as f64)
            .sum::<f64>()
            / 8.0;
        assert!((r.aggressiveness - expected).abs() < 1e-12);
    }

    #[test]
    fn all_zero_prediction_never_misses() {
        let eom = [0, 1, 5, 10, 30, 30, 30, 2, 3, 29];
        let r = run(&[0; N], &eom, &[0; N]);
        assert_eq!(r.mr, 0.0);
        assert_eq!(r.aggressiveness, 31.0);
        let mse = eom.iter().map(|&e| (e as f64).powi(2)).sum::<f64>() / N as f64;
        assert!((r.mse - mse).abs() < 1e-12);
    }

    #[test]
    fn one_step_late_misses_every_cell_below_t() {
        let eom = [0, 1, 5, 10, 20, 30, 30, 2, 3, 29];
        let late: Vec<u8> = eom.iter().map(|&e| (e + 1).min(30) * 8).collect();
        let r = run(&late, &eom, &[0; N]);
        // Cells with E < 30 are all late: 8 of 10.
        assert_eq!(r.mr, 80.0);
        assert!((r.mse - 0.8).abs() < 1e-12);
        // An eighth of a step late is late too.
        let eighth: Vec<u8> = eom.iter().map(|&e| (e * 8 + 1).min(240)).collect();
        assert_eq!(run(&eighth, &eom, &[0; N]).mr, 80.0);
    }

    #[test]
    fn unseen_vehicle_half_covered() {
        let eom = [30; N];
        let mut unseen = [0u8; N];
        unseen[..4].fill(1);
        // Two of the four unseen cells predicted in (0, T): IoU 0.5, not above 0.5.
        let mut pred = [240u8; N];
        pred[0] = 80;
        pred[1] = 1;
        let r = run(&pred, &eom, &unseen);
        assert_eq!((r.ur_03, r.ur_05, r.ur_07), (100.0, 0.0, 0.0));
        // P = 0 is not a prediction of an arriving vehicle: it does not count.
        pred[1] = 0;
        let r = run(&pred, &eom, &unseen);
        assert_eq!(r.ur_03, 0.0);
        // Samples without unseen cells do not enter UR.
        let mut m = Metrics::default();
        m.add(&pred, &eom, &[0; N], &[true; N]);
        assert_eq!(m.unseen_samples(), 0);
        assert_eq!(m.row().ur_03, 0.0);
    }

    /// Three late cells, one of them an unseen vehicle's: a tenth of the
    /// cells are missed there, two tenths elsewhere.
    #[test]
    fn misses_split_between_unseen_cells_and_the_rest() {
        let eom = [5; N];
        let mut pred = bits(&[5; N]);
        pred[..3].fill(6 * 8);
        let mut unseen = [0u8; N];
        unseen[2..6].fill(1);
        let r = run(&pred, &eom, &unseen);
        assert_eq!((r.mr, r.mr_unseen), (30.0, 10.0));
        let mut a = Metrics::default();
        a.add(&pred, &eom, &unseen, &[true; N]);
        let b = a.clone();
        assert_eq!(a.merge(&b).row().mr_unseen, 10.0);
    }

    #[test]
    fn drivable_restriction_and_merge() {
        let eom = [0, 5, 5, 5, 5, 5, 5, 5, 5, 5];
        let pred = bits(&[1, 5, 5, 5, 5, 5, 5, 5, 5, 5]);
        let mut drivable = [true; N];
        drivable[0] = false;
        let mut a = Metrics::default();
        a.add(&pred, &eom, &[0; N], &drivable);
        assert_eq!(a.row().mr, 10.0);
        assert_eq!(a.row().mr_drivable, 0.0);
        let b = a.clone();
        assert_eq!(a.merge(&b).row(), b.row());
    }
}
