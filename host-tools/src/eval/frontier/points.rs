//! Points on a curve, the operating points chosen on calibration, the
//! best case read on validation, and the file `frontier` writes.

use super::Knob;
use crate::eval::metrics::Row;
use serde::{Deserialize, Serialize};

/// What `eomap frontier` writes to `frontier.json`, and `eomap report` reads.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FrontierReport {
    /// The set operating points are chosen on.
    pub calib: SetReport,
    /// The set they are read on.
    pub val: SetReport,
    /// [`super::BUDGETS`].
    pub budgets: Vec<f64>,
    /// [`super::MR_TARGETS`].
    pub mr_targets: Vec<f64>,
    /// The trivial map on the validation set: every decided cell one code below `T`.
    pub trivial: Row,
    /// Every method's curve, in the order of the tables.
    pub curves: Vec<Curve>,
}

/// One set of a frontier.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SetReport {
    /// The folder read.
    pub path: String,
    /// The shards' source (`simulated`, or a recorded dataset).
    pub source: String,
    /// Samples read.
    pub samples: usize,
}

/// A knob's metrics on both sets.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct Point {
    /// The knob.
    #[serde(flatten)]
    pub knob: Knob,
    /// On the calibration set.
    pub calib: Row,
    /// On the validation set.
    pub val: Row,
}

/// One method's curve and the operating points chosen on it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Curve {
    /// Method name.
    pub method: String,
    /// Every knob tried.
    pub points: Vec<Point>,
    /// The knob as shipped (physics and `ci` as `eval` runs them, the
    /// models as shipped); none for the oracle, which ships nothing.
    pub shipped: Option<Point>,
    /// For each budget of [`BUDGETS`]: the point with the lowest calibration MR within it.
    pub at_aggressiveness: Vec<Option<Point>>,
    /// For each target of [`MR_TARGETS`]: the point with the lowest calibration aggressiveness meeting it.
    pub at_mr: Vec<Option<Point>>,
    /// For each budget of [`BUDGETS`]: the best case on validation
    /// ([`best_case_within`]), chosen there, not on calibration.
    pub best_case_at_aggressiveness: Vec<Option<BestCase>>,
}

/// The lowest MR a method's curve reaches within a budget on the
/// validation set itself, two of its points mixed over cells.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BestCase {
    /// MR %, on validation.
    pub mr: f64,
    /// Aggressiveness, on validation: the budget itself unless no point reaches it.
    pub aggressiveness: f64,
}

/// The lowest MR within `budget` on a set's own `(aggressiveness, MR)`
/// points, where a map may also take one point on a share `w` of its cells
/// and another on the rest: MR and aggressiveness are sums over cells, so
/// such a map sits, on average, on the line between the two. That reads
/// every method at the budget itself, free of where a calibration set's
/// choice lands, so methods compare on even terms; it is a best case (the
/// set chose its own points), not an operating point.
pub fn best_case_within(points: &[(f64, f64)], budget: f64) -> Option<BestCase> {
    let mut best: Option<BestCase> = None;
    let mut consider = |c: BestCase| {
        if best.is_none_or(|b| {
            (c.mr, c.aggressiveness)
                .total_cmp_pair(&(b.mr, b.aggressiveness))
                .is_lt()
        }) {
            best = Some(c);
        }
    };
    for &(a_lo, mr_lo) in points.iter().filter(|p| p.0 <= budget) {
        consider(BestCase {
            mr: mr_lo,
            aggressiveness: a_lo,
        });
        for &(a_hi, mr_hi) in points.iter().filter(|p| p.0 > budget) {
            // The share on the lower point that spends the budget exactly.
            let w = (a_hi - budget) / (a_hi - a_lo);
            consider(BestCase {
                mr: w * mr_lo + (1.0 - w) * mr_hi,
                aggressiveness: budget,
            });
        }
    }
    best
}

/// The point with the lowest calibration MR at calibration aggressiveness ≤ `budget`.
pub fn lowest_mr_within(points: &[Point], budget: f64) -> Option<Point> {
    points
        .iter()
        .copied()
        .filter(|p| p.calib.aggressiveness <= budget)
        .min_by(|a, b| (a.calib.mr, a.calib.aggressiveness).total_cmp_pair(&(b.calib.mr, b.calib.aggressiveness)))
}

/// The point with the lowest calibration aggressiveness at calibration MR ≤ `target`.
pub fn least_aggressive_meeting(points: &[Point], target: f64) -> Option<Point> {
    points
        .iter()
        .copied()
        .filter(|p| p.calib.mr <= target)
        .min_by(|a, b| (a.calib.aggressiveness, a.calib.mr).total_cmp_pair(&(b.calib.aggressiveness, b.calib.mr)))
}

/// Lexicographic total order on pairs of floats.
trait TotalCmpPair {
    fn total_cmp_pair(&self, other: &Self) -> std::cmp::Ordering;
}

impl TotalCmpPair for (f64, f64) {
    fn total_cmp_pair(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0).then(self.1.total_cmp(&other.1))
    }
}

/// The lower envelope of a curve on the validation set: points no other
/// point beats on both MR and aggressiveness, by aggressiveness.
pub fn pareto(points: &[Point]) -> Vec<(f64, f64)> {
    let mut v: Vec<(f64, f64)> = points.iter().map(|p| (p.val.aggressiveness, p.val.mr)).collect();
    v.sort_by(|a, b| a.total_cmp_pair(b));
    let mut front: Vec<(f64, f64)> = Vec::new();
    for (a, m) in v {
        if front.last().is_none_or(|&(_, best)| m < best) {
            front.push((a, m));
        }
    }
    front
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_best_case_mixes_the_points_either_side_of_the_budget() {
        // (aggressiveness, MR): a convex curve and one point above it.
        let points = [(2.0, 3.0), (4.0, 1.0), (8.0, 0.5), (5.0, 2.0)];
        // Halfway between 2 and 4.
        assert_eq!(
            best_case_within(&points, 3.0),
            Some(BestCase {
                mr: 2.0,
                aggressiveness: 3.0
            })
        );
        // A point at the budget is itself the best.
        assert_eq!(best_case_within(&points, 4.0).map(|b| b.mr), Some(1.0));
        // Between 4 and 8, a quarter of the way: the point at 5 is above the line.
        assert_eq!(best_case_within(&points, 5.0).map(|b| b.mr), Some(0.875));
        // Past every point: the best point there, at its own aggressiveness.
        assert_eq!(
            best_case_within(&points, 20.0),
            Some(BestCase {
                mr: 0.5,
                aggressiveness: 8.0
            })
        );
        // Short of every point: nothing is within the budget.
        assert_eq!(best_case_within(&points, 1.0), None);
        assert_eq!(best_case_within(&[], 3.0), None);
    }

    /// Operating points are chosen on the calibration rows and read on the
    /// validation rows: a knob that looks best on validation but breaks the
    /// budget on calibration is not chosen.
    #[test]
    fn the_choice_is_made_on_calibration_and_read_on_validation() {
        let p = |steps, calib: Row, val: Row| Point {
            knob: Knob::Shift { steps, dilate: false },
            calib,
            val,
        };
        let points = vec![
            p(0, Row::of(2.0, 2.5), Row::of(1.9, 2.6)),
            p(1, Row::of(1.5, 3.5), Row::of(0.5, 2.9)), // over budget 3 on calibration
            p(2, Row::of(1.0, 5.0), Row::of(0.9, 5.2)),
        ];
        let pick = |budget: f64| lowest_mr_within(&points, budget).map(|q| q.val.mr);
        assert_eq!(pick(3.0), Some(1.9));
        assert_eq!(pick(6.0), Some(0.9));
        assert_eq!(pick(2.0), None);
        let least = |target: f64| least_aggressive_meeting(&points, target).map(|q| q.val.aggressiveness);
        assert_eq!(least(1.6), Some(2.9));
        assert_eq!(least(1.2), Some(5.2));
        assert_eq!(least(0.5), None);
        let front = pareto(&points);
        assert_eq!(front, vec![(2.6, 1.9), (2.9, 0.5)]);
    }
}
