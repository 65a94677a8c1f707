//! The tie margin `(δ, δ_s)` a distributional blob is written with
//! (`eomap::ops::cdf_head`): of those that keep the int8 map never later
//! than the float map's on the decided calibration cells, the one that
//! costs the least aggressiveness. `eomap check`'s bar on other data is
//! looser, later on at most [`MAX_LATER_PERCENT`] of the cells and by at
//! most [`MAX_LATER_CODES`]: a margin chosen to meet that bar exactly on
//! the calibration set met it there and missed it on a fresh set (one cell
//! in 2.4 M two steps late, `docs/log/2026-12-22-model-card.md`), and never later on
//! calibration costs 0.01 more aggressiveness.
//!
//! The int8 probabilities are a little off the float ones, and where two
//! steps' expected costs nearly tie that alone decides which wins. A margin
//! leans such ties early; a wider one never makes a cell later. `δ` alone
//! needs to be wide to catch the nearly flat cost curves (a cell moved by
//! up to the whole horizon), and then leans every near tie between
//! neighbours too; `δ_s` grows with the distance, so it catches those for
//! less (`docs/log/2026-12-22-model-card.md`). The [`grid`] of both is tried on maps of one
//! network run per sample; what the lean costs (aggressiveness, MR) is
//! measured on the same cells.

use crate::data::shard::Shard;
use crate::eval::agreement::Agreement;
use crate::eval::methods::Int8;
use crate::eval::metrics::{Metrics, Row};
use anyhow::{Context, Result};
use eomap::ops::cdf_head::TieMargin;

/// `eomap check`'s bar: the share of decided cells (%) on which int8 may be later than float.
pub const MAX_LATER_PERCENT: f64 = crate::eval::agreement::DISTRIBUTION_MAX_LATER_PERCENT;
/// `eomap check`'s bar: the most a cell may be later than float, in codes (one step).
pub const MAX_LATER_CODES: i64 = crate::eval::agreement::DISTRIBUTION_MAX_LATER_CODES;

/// The margins tried, `Q24`, [`TieMargin::NONE`] first: `δ` from 0 to
/// `2^11` (`1.2e-4`: above it `δ` alone costs more than the bar allows on
/// the shipped model) and `δ_s` from 0 to `2^10` a step (`6e-5`; the
/// shipped `λ` is 37,060). `2^8` is one `Q16` unit of the table's probabilities.
pub fn grid() -> Vec<TieMargin> {
    const BASE: [i32; 8] = [0, 128, 256, 384, 512, 768, 1024, 2048];
    const PER_STEP: [i32; 10] = [0, 32, 64, 128, 192, 256, 384, 512, 768, 1024];
    BASE.iter()
        .flat_map(|&base| PER_STEP.iter().map(move |&per_step| TieMargin { base, per_step }))
        .collect()
}

/// How int8 at one margin stands against float on the calibration cells.
#[derive(Clone, Copy, Debug)]
pub struct AtMargin {
    /// The margin.
    pub margin: TieMargin,
    /// Share of decided cells where int8 is later than float, %.
    pub later: f64,
    /// The most any decided cell is later than float, codes (0 if none).
    pub most_later_codes: i64,
    /// Share of decided cells where int8 and float take the same step, %.
    pub same_step: f64,
    /// int8's metrics.
    pub int8: Row,
}

impl AtMargin {
    /// Whether this margin meets `check`'s bar.
    pub fn meets_bar(&self) -> bool {
        self.later <= MAX_LATER_PERCENT && self.most_later_codes <= MAX_LATER_CODES
    }

    /// Whether int8 is never later than float here: what the choice asks of the calibration set.
    pub fn never_later(&self) -> bool {
        self.most_later_codes == 0
    }
}

/// The margin chosen, with what it was chosen against.
#[derive(Clone, Debug)]
pub struct Choice {
    /// The margin of the grid never later at the least int8 aggressiveness,
    /// or the one least often later when none is ([`Choice::met`] says which).
    pub chosen: AtMargin,
    /// Without a margin.
    pub none: AtMargin,
    /// Whether the chosen margin is never later on the calibration set.
    pub met: bool,
    /// The float model's metrics on the same samples.
    pub float: Row,
    /// Every margin tried, [`grid`]'s order.
    pub tried: Vec<AtMargin>,
}

/// The margin for `blob` (a distributional head) on the first samples of
/// `data` that `float` holds the float model's maps of.
pub fn choose(blob: &[u8], float: &[Vec<u8>], data: &Shard) -> Result<Choice> {
    let int8 = Int8::parse(blob)?;
    let tradeoff = int8
        .model_tradeoff()
        .context("the blob has a map head: it has no tie margin")?;
    let decisions: Vec<eomap::Decision> = grid()
        .into_iter()
        .map(|tie_margin| eomap::Decision { tradeoff, tie_margin })
        .collect();
    let maps = int8.decision_maps(data, float.len(), &decisions)?;
    let rows: Vec<AtMargin> = decisions
        .iter()
        .zip(&maps)
        .map(|(d, maps)| at_margin(d.tie_margin, float, maps, data))
        .collect();
    let none = *rows.first().context("no margin tried")?;
    let cheapest = rows
        .iter()
        .copied()
        .filter(AtMargin::never_later)
        .min_by(|a, b| a.int8.aggressiveness.total_cmp(&b.int8.aggressiveness));
    let least_late = rows
        .iter()
        .copied()
        .min_by(|a, b| {
            (a.later, a.most_later_codes)
                .partial_cmp(&(b.later, b.most_later_codes))
                .unwrap_or(std::cmp::Ordering::Equal)
        })
        .unwrap_or(none);
    Ok(Choice {
        chosen: cheapest.unwrap_or(least_late),
        none,
        met: cheapest.is_some(),
        float: metrics_of(float, data),
        tried: rows,
    })
}

fn metrics_of(maps: &[Vec<u8>], data: &Shard) -> Row {
    let mut m = Metrics::default();
    for (i, b) in maps.iter().enumerate() {
        m.add_sample(b, data, i);
    }
    m.row()
}

fn at_margin(margin: TieMargin, float: &[Vec<u8>], int8: &[Vec<u8>], data: &Shard) -> AtMargin {
    let agreement = Agreement::of(float, int8, data);
    AtMargin {
        margin,
        later: agreement.later_percent(),
        most_later_codes: agreement.most_later_codes(),
        same_step: agreement.within_percent(0),
        int8: metrics_of(int8, data),
    }
}

/// `choice` with the margin the user fixed in place of the chosen one,
/// measured the same way.
pub fn at(blob: &[u8], margin: TieMargin, float: &[Vec<u8>], data: &Shard, choice: Choice) -> Result<Choice> {
    let int8 = Int8::parse(blob)?;
    let tradeoff = int8
        .model_tradeoff()
        .context("the blob has a map head: it has no tie margin")?;
    let decision = eomap::Decision {
        tradeoff,
        tie_margin: margin,
    };
    let maps = int8.decision_maps(data, float.len(), &[decision])?;
    let chosen = at_margin(margin, float, maps.first().context("no maps")?, data);
    Ok(Choice {
        met: chosen.never_later(),
        chosen,
        ..choice
    })
}
