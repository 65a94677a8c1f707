//! Every method's MR–aggressiveness trade-off, compared where it matters:
//! at the same aggressiveness (`DESIGN.md`, "MR is read against
//! aggressiveness, never alone").
//!
//! Each method moves along its curve by one knob family:
//! - physics (CV, CA, CM, CY): a time shift `k` (`P' = clip(P − k, 0, T)` on
//!   cells with `P > 0`) and a 1-cell dilation over drivable cells;
//! - `ci`: its entry speed `v_in` and a time shift;
//! - the float model: a head-bias shift (the logit lowered by `s`, as
//!   `eomap margin` does);
//! - the int8 model: its head table's offset (`o` eighths of a step off
//!   every entry between 0 and `T`, as `quantize --max-later` does),
//!   applied exactly to its offset-0 map.
//!
//! Each knob's metrics are sums over samples ([`Sums`]), added to chunk by
//! chunk as a set streams by, so memory does not grow with the sets.
//!
//! Operating points are chosen on the calibration set and read on the
//! validation set: for each aggressiveness budget, the knob with the lowest
//! calibration MR within it; for each MR target, the knob with the lowest
//! calibration aggressiveness that meets it. Beside every UR stands the UR
//! of the trivial map (every decided cell one code below `T`) on the same
//! samples: a UR near it says nothing.

mod knobs;
mod methods;
mod oracle_bases;
mod plot;
mod points;
mod sums;
mod tables;

pub use knobs::{describe_floor, dilate, floor_by_prior, knobs, lower_table, rule_bases, shift, Base, FLOOR_STEPS};
pub use methods::{
    cdf_tradeoffs, measure, oracle_decisions, tradeoff_grid, FloatMaps, Measured, Methods, CHUNK_SAMPLES, FLOAT_SHIFTS,
};
pub use oracle_bases::{oracle_bases, OracleBases, OracleDecisions, OracleTables};
pub use plot::{plot, plot_svg};
pub use points::{
    best_case_within, least_aggressive_meeting, lowest_mr_within, pareto, BestCase, Curve, FrontierReport, Point,
    SetReport,
};
pub use sums::{curve, curve_of_sums, row_at, trivial_metrics, trivial_row, Sums};
pub use tables::format_tables;

use serde::{Deserialize, Serialize};

/// Aggressiveness budgets of the table.
pub const BUDGETS: [f64; 6] = [3.0, 4.0, 6.0, 8.0, 10.0, 13.0];
/// MR targets of the table, %.
pub const MR_TARGETS: [f64; 3] = [1.0, 0.6, 0.3];

pub(super) const FREE: u8 = (eomap::geometry::T * 8) as u8;

/// A point on a method's curve: which knob, at which value.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "knob", rename_all = "snake_case")]
pub enum Knob {
    /// Physics: earlier by `steps` (later if negative), after an optional 1-cell dilation.
    Shift {
        /// Steps earlier.
        steps: i32,
        /// Dilate by one cell first.
        dilate: bool,
    },
    /// `ci`: entry speed and a time shift.
    Inflow {
        /// m/s.
        v_in: f32,
        /// Steps earlier.
        steps: i32,
    },
    /// Float: logits taken off the head's bias.
    HeadBias {
        /// Logits.
        logits: f64,
    },
    /// Float with a distributional head: the decision's trade-off.
    Tradeoff {
        /// Miss probability one step of aggressiveness is worth.
        lambda: f64,
    },
    /// int8: eighths of a step taken off the head table (added if negative).
    HeadOffset {
        /// Eighths of a step.
        eighths: i16,
    },
    /// A distributional model at a trade-off, its map then never later than
    /// the physics prior channel's step moved `steps` earlier ([`floor_by_prior`]).
    TradeoffFloor {
        /// Miss probability one step of aggressiveness is worth.
        lambda: f64,
        /// Steps the prior's step is moved earlier.
        steps: u8,
        /// Cells the prior is first dilated by through the drivable area
        /// (0-2), as the physics baselines' dilation spreads a map.
        dilation: u8,
    },
}

impl Knob {
    /// Short text for tables.
    pub fn describe(&self) -> String {
        match *self {
            Knob::Shift { steps, dilate } => format!("shift {steps:+}{}", if dilate { ", dilated" } else { "" }),
            Knob::Inflow { v_in, steps } => format!("v_in {v_in} m/s, shift {steps:+}"),
            Knob::HeadBias { logits } => format!("bias {:+.2}", -logits),
            Knob::Tradeoff { lambda } => format!("lambda {lambda:.2e}"),
            Knob::HeadOffset { eighths } => format!("offset {eighths}/8"),
            Knob::TradeoffFloor {
                lambda,
                steps,
                dilation,
            } => {
                format!(
                    "lambda {lambda:.2e}, {}",
                    describe_floor(eomap::ops::floor::Floor { steps, dilation })
                )
            }
        }
    }
}
