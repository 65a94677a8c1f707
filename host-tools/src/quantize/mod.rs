//! Post-training quantization with TFLite's conventions, to the kernel's blob.
//!
//! - Weights: int8, symmetric per output channel, `[-127, 127]`.
//! - Activations: asymmetric per tensor, of [`Options::activation_bits`]
//!   ([`default_grids`]: 12 for a map head, 13 for a distributional one; on
//!   int8 grids the map could not follow float cell by cell,
//!   `docs/log/2026-12-22-model-card.md`), ranges calibrated on real samples by
//!   one of three [`RangeMethod`]s and widened by a headroom
//!   ([`calibrate::DEFAULT_HEADROOM`], for activations past what calibration
//!   saw); the quantizer tries all three methods and keeps
//!   the one whose quantized model agrees best with the float one on the
//!   calibration set (most decided cells within one `U5F3` code, then the
//!   smallest mean absolute difference).
//! - Shared scales where the contract requires them: a max-pool and an
//!   upsample keep their input's scale, and the two inputs of a concatenation
//!   share one (union of their ranges).
//! - Biases `int32` at `in_scale · w_scale`; requantization multipliers by
//!   `quantize_multiplier`; every range method is tried with and without
//!   [`bias::bias_correction`], and the combination that agrees best is kept; the
//!   softmax's exponential table and the head's
//!   `min(31 · sigmoid, T)` table are computed here and stored in the blob.
//! - The head never has a quantized logit: its accumulator is requantized
//!   straight to the index of a table of `2^head_bits` entries
//!   ([`default_grids`]) over [`calibrate::HEAD_LOGIT_RANGE`], where the
//!   output is not yet 0 or `T` in `U5F3`. Each entry takes the lowest logit
//!   its index stands for ([`params::head_table`]), so the table itself never
//!   makes int8 later than float.
//! - A distributional head (`--head cdf`) is quantized the same way, one
//!   weight scale and requantization per bin, onto one shared table of
//!   `Q24` probabilities over [`calibrate::CDF_LOGIT_RANGE`], read between
//!   entries at 8 bits finer
//!   ([`params::cdf_table`]), with the model's trade-off `λ` in the record
//!   (`eomap::ops::cdf_head`).
//! - No offset by default: the head table is used as the float head gives
//!   it. `--max-later P` (and `--safe`, P = [`SAFE_LATER_PERCENT`]) lowers it
//!   by the smallest offset (in 1/8 steps; `T` entries stay `T`, and no entry
//!   above 0 goes below 1/8) that keeps int8 later than float on at most P %
//!   of calibration cells; its cost in aggressiveness and MR is reported.
//! - A distributional head's map is a decision between steps whose costs
//!   often nearly tie, and the int8 probabilities tip such ties either way.
//!   Its blob gets the tie margin ([`tie`]) that keeps int8 no later than
//!   float on all but [`tie::MAX_LATER_PERCENT`] of decided calibration
//!   cells, none by more than a step, at the least aggressiveness; its cost
//!   is reported.
//!
//! The parts: [`calibrate`] (activation ranges), [`params`] (the blob's
//! parameters and tables), [`bias`] (bias correction), [`report`] (per-layer
//! SQNR), [`tie`] (the tie margin) and the search here (range method, bias
//! correction, head offset).

pub mod bias;
pub mod calibrate;
pub mod params;
pub mod report;
pub mod tie;

use crate::data::shard::Shard;
use crate::eval::agreement::Agreement;
use crate::eval::methods::Int8;
use crate::eval::metrics::{Metrics, Row};
use crate::float::model::{FloatModel, HeadKind};
use anyhow::{bail, Context, Result};
use bias::bias_correction;
use calibrate::{activation_params, observe, Grids, QParams, RangeMethod};
use eomap::ops::ActivationBits;
use eomap::Weights;

/// `--safe`: the share of calibration cells (%) on which int8 may be later than float.
pub const SAFE_LATER_PERCENT: f64 = 0.1;
/// Bits of a map head's table index: 4096 entries, 4 KiB of flash.
pub const DEFAULT_HEAD_BITS: u32 = 12;

/// The largest head offset tried, in 1/8 steps (10 steps).
pub const MAX_HEAD_OFFSET: u8 = 80;

/// Most bits of a head's table index the kernel runs: 12 for a map head
/// ([`eomap::ops::head::MAX_TABLE_LEN`]), 14 for a distributional one
/// ([`eomap::ops::cdf_head::MAX_TABLE_LEN`]).
pub fn most_head_bits(head: HeadKind) -> u32 {
    match head {
        HeadKind::Map => eomap::ops::head::MAX_TABLE_LEN,
        HeadKind::Cdf { .. } => eomap::ops::cdf_head::MAX_TABLE_LEN,
    }
    .trailing_zeros()
}

/// The grids `eomap quantize` writes unless told otherwise, by head:
/// `(activation bits, bits of the head's table index)`.
///
/// A map head: 12 and [`DEFAULT_HEAD_BITS`]. A distributional head: the
/// widest activations the kernel runs, [`ActivationBits::MAX`] (16), and a
/// table of [`DEFAULT_HEAD_BITS`] (4,096 `Q24` entries, 16 KiB of flash,
/// read between entries at 8 bits finer). Its map is the cheapest of 31
/// steps whose costs often nearly tie, and coarser grids tip such ties: at
/// 12 and 12 bits (a `Q16` table, no interpolation) the shipped model's
/// blob was later than float on 0.5-0.7 % of cells, at 13 and 14 on
/// 0.27-0.31 % (`docs/log/2026-12-22-model-card.md`), at 16 bits with the
/// interpolated table on about 0.02 % (`docs/log/2026-12-24-agreement.md`).
pub fn default_grids(head: HeadKind) -> (ActivationBits, u32) {
    match head {
        HeadKind::Map => (ActivationBits::INT12, DEFAULT_HEAD_BITS),
        HeadKind::Cdf { .. } => (ActivationBits::MAX_WIDTH, DEFAULT_HEAD_BITS),
    }
}

/// One way of calibrating, and how well its int8 model agrees with float.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    /// How the activation ranges were chosen.
    pub method: RangeMethod,
    /// Whether [`bias::bias_correction`] was applied.
    pub bias_corrected: bool,
    /// Share of decided calibration cells within one code of float, %.
    pub within_one: f64,
    /// Share of decided calibration cells where int8 is later than float, %.
    pub later: f64,
    /// Mean |int8 − float|, steps.
    pub mean_diff: f64,
}

/// How to quantize.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Calibration samples used at most.
    pub limit: usize,
    /// Bits of the head's table index (8..=12 for a map head, 8..=14 for a distributional one).
    pub head_bits: u32,
    /// Bits of every activation (8..=16).
    pub activation_bits: ActivationBits,
    /// Every activation range widened by this factor ([`Grids::headroom`]).
    pub headroom: f32,
    /// Lower the head table until int8 is later than float on at most this
    /// share (%) of calibration cells; `None`: no offset.
    pub max_later: Option<f64>,
    /// Also report the map with these layers' activations on the finer grid
    /// and the rest int8 ([`report::RoundingSources::wide`]).
    pub wide: Option<report::Wide>,
    /// A distributional head's tie margin; `None`: the one [`tie::choose`]
    /// picks on the calibration set.
    pub tie_margin: Option<eomap::ops::cdf_head::TieMargin>,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            limit: 512,
            head_bits: DEFAULT_HEAD_BITS,
            activation_bits: ActivationBits::INT12,
            headroom: calibrate::DEFAULT_HEADROOM,
            max_later: None,
            wide: None,
            tie_margin: None,
        }
    }
}

/// What `quantize` produced.
pub struct Quantized {
    /// The blob.
    pub blob: Vec<u8>,
    /// Every calibration tried, with its agreement on the calibration set (head offset 0).
    pub tried: Vec<Calibration>,
    /// The one kept: most decided cells within one code, then the smallest mean difference.
    pub kept: Calibration,
    /// Head offset in 1/8 steps.
    pub head_offset: u8,
    /// Entries of the head table.
    pub head_len: usize,
    /// Cell-level agreement on the calibration set, as shipped.
    pub agreement: Agreement,
    /// Calibration metrics of int8 without the offset and with it, and of float.
    pub offset_cost: OffsetCost,
    /// Per-layer report.
    pub layers: Vec<report::LayerReport>,
    /// What each kind of rounding, on every layer at once, does to the map.
    pub sources: report::RoundingSources,
    /// A distributional head's tie margin: how int8 stood against float
    /// without one and with the one written, on the calibration set.
    pub tie: Option<tie::Choice>,
}

/// What the head offset costs, on the calibration set.
#[derive(Clone, Copy, Debug)]
pub struct OffsetCost {
    /// int8 later than float, % of cells: without the offset, with it.
    pub later: (f64, f64),
    /// Metrics of the float model.
    pub float: Row,
    /// Metrics of int8 without the offset.
    pub plain: Row,
    /// Metrics of int8 with the offset.
    pub offset: Row,
}

fn calibration_row(bits: &[Vec<u8>], data: &Shard) -> Row {
    let mut m = Metrics::default();
    for (i, b) in bits.iter().enumerate() {
        m.add_sample(b, data, i);
    }
    m.row()
}

/// Refuses weights trained with a part ablated: the int8 kernel runs the whole network.
pub fn ensure_whole_network(model: &FloatModel) -> Result<()> {
    if !model.attention || !model.prior {
        bail!("the weights were trained with a part ablated (--ablate): the int8 kernel runs the whole network");
    }
    Ok(())
}

/// Calibration samples the per-layer and rounding-source reports run on (at most).
pub const REPORT_SAMPLES: usize = 64;

/// The calibration the search keeps, with its activation parameters and
/// its int8 maps at offset 0 (reused, not predicted again).
struct Kept {
    calibration: Calibration,
    act: Vec<Option<QParams>>,
    maps: Vec<Vec<u8>>,
}

/// Quantizes `model` with calibration `data` as `options` say.
pub fn quantize(model: &FloatModel, data: &Shard, options: Options) -> Result<Quantized> {
    quantize_with_tie_set(model, data, None, options)
}

/// [`quantize`], a distributional head's tie margin chosen on every sample
/// of `tie_set` instead of on the first [`Options::limit`] of `data`: the
/// margin guards against rare near ties (a cell in a million), which a
/// larger set shows where the ranges' 512 samples do not.
pub fn quantize_with_tie_set(
    model: &FloatModel,
    data: &Shard,
    tie_set: Option<&Shard>,
    options: Options,
) -> Result<Quantized> {
    ensure_whole_network(model)?;
    if data.is_empty() {
        bail!("the calibration set is empty");
    }
    let most_head_bits = most_head_bits(model.head);
    if !(8..=most_head_bits).contains(&options.head_bits) {
        bail!(
            "this head's table index has 8 to {most_head_bits} bits, not {}",
            options.head_bits
        );
    }
    let head_len = 1usize << options.head_bits;
    let bits = options.activation_bits;
    if !calibrate::HEADROOMS.contains(&options.headroom) {
        let (low, high) = (calibrate::HEADROOMS.start(), calibrate::HEADROOMS.end());
        bail!("the range headroom is {low} to {high}, not {}", options.headroom);
    }
    if options.max_later.is_some() && model.head != HeadKind::Map {
        bail!(
            "--max-later and --safe lower a map head's table; a distributional head (--head cdf) moves \
             by its trade-off instead: choose it with `eomap margin` before quantizing"
        );
    }
    let grids = Grids {
        head_len,
        head: model.head.kind(),
        bits,
        headroom: options.headroom,
    };
    let n = data.len().min(options.limit);
    let obs = observe(model, data, n)?;
    let mut float = vec![Vec::new(); n];
    crate::float::predict_bits(model, data, n, 16, |i, bits| float[i] = bits)?;
    let correction = bias_correction(model, data, n)?;
    let mut tried = Vec::new();
    let mut best: Option<Kept> = None;
    for method in RangeMethod::ALL {
        let act = activation_params(&obs, method, &grids);
        for bias_corrected in [false, true] {
            let shifts: &[Option<Vec<f64>>] = if bias_corrected { &correction } else { &[] };
            let blob = params::blob(model, &act, (head_len, 0), shifts, bits)?;
            let maps = Int8::parse(&blob)?.predict_all(data, n)?;
            let agreement = Agreement::of(&float, &maps, data);
            let here = Calibration {
                method,
                bias_corrected,
                within_one: agreement.within_percent(1),
                later: agreement.later_percent(),
                mean_diff: agreement.mean_diff_steps(),
            };
            tried.push(here);
            let key = |c: &Calibration| (-c.within_one, c.mean_diff);
            if best.as_ref().is_none_or(|b| key(&here) < key(&b.calibration)) {
                best = Some(Kept {
                    calibration: here,
                    act: act.clone(),
                    maps,
                });
            }
        }
    }
    let Kept {
        calibration: kept,
        act,
        maps: plain,
    } = best.context("no range method")?;
    let correction = if kept.bias_corrected { correction } else { Vec::new() };
    let predict_at = |offset: u8| -> Result<Vec<Vec<u8>>> {
        Int8::parse(&params::blob(model, &act, (head_len, offset), &correction, bits)?)?.predict_all(data, n)
    };
    let later_at = |bits: &[Vec<u8>]| Agreement::of(&float, bits, data).later_percent();
    let head_offset = match options.max_later {
        None => 0,
        Some(target) => {
            // Lateness falls as the offset grows: bisect for the smallest offset that meets the target.
            let (mut lo, mut hi) = (0u8, MAX_HEAD_OFFSET);
            if later_at(&plain) <= target {
                hi = 0;
            }
            while lo < hi {
                let mid = lo + (hi - lo) / 2;
                if later_at(&predict_at(mid)?) <= target {
                    hi = mid;
                } else {
                    lo = mid + 1;
                }
            }
            hi
        }
    };
    let mut blob = params::blob(model, &act, (head_len, head_offset), &correction, bits)?;
    let tie = match model.head {
        HeadKind::Map => None,
        HeadKind::Cdf { .. } => {
            // The tie set's own float maps; the calibration set's are at hand.
            let set_maps: Vec<Vec<u8>>;
            let (tie_data, tie_float): (&Shard, &[Vec<u8>]) = match tie_set {
                Some(set) if !set.is_empty() => {
                    let mut maps = vec![Vec::new(); set.len()];
                    crate::float::predict_bits(model, set, set.len(), 16, |i, bits| maps[i] = bits)?;
                    set_maps = maps;
                    (set, &set_maps)
                }
                Some(_) => bail!("the tie margin's calibration set is empty"),
                None => (data, float.get(..n).unwrap_or(&float)),
            };
            let mut choice = tie::choose(&blob, tie_float, tie_data)?;
            if let Some(margin) = options.tie_margin {
                choice = tie::at(&blob, margin, tie_float, tie_data, choice)?;
            }
            blob = rewrite(&blob, |w| w.with_tie_margin(choice.chosen.margin))?;
            Some(choice)
        }
    };
    // Never hand out a blob the kernel would refuse.
    Weights::parse(&blob).map_err(|e| anyhow::anyhow!("the quantized blob does not pass the kernel's checks: {e}"))?;
    let leans = tie
        .as_ref()
        .is_some_and(|t| t.chosen.margin != eomap::ops::cdf_head::TieMargin::NONE);
    let shipped = if head_offset == 0 && !leans {
        plain.clone()
    } else {
        Int8::parse(&blob)?.predict_all(data, n)?
    };
    let offset_cost = OffsetCost {
        later: (later_at(&plain), later_at(&shipped)),
        float: calibration_row(&float, data),
        plain: calibration_row(&plain, data),
        offset: calibration_row(&shipped, data),
    };
    let agreement = Agreement::of(&float, &shipped, data);
    let layers = report::layer_report(model, &blob, &act, data, &float, n.min(REPORT_SAMPLES))?;
    let full_range = activation_params(&obs, RangeMethod::MinMax, &Grids { headroom: 1.0, ..grids });
    let sources = report::rounding_sources(
        model,
        &act,
        &correction,
        &full_range,
        options.wide.as_ref(),
        data,
        float.get(..n.min(REPORT_SAMPLES)).unwrap_or(&float),
    )?;
    Ok(Quantized {
        blob,
        tried,
        kept,
        head_offset,
        head_len,
        agreement,
        offset_cost,
        layers,
        sources,
        tie,
    })
}

/// `blob` with the physics floor `floor` (`None`: none) written into its
/// head record ([`eomap::Weights::with_floor`]), re-encoded and checked:
/// every other byte's meaning is kept.
pub fn with_floor(blob: &[u8], floor: Option<eomap::ops::floor::Floor>) -> Result<Vec<u8>> {
    let out = rewrite(blob, |w| w.with_floor(floor)).with_context(|| format!("physics floor {floor:?}"))?;
    let again = eomap::Weights::parse(&out).map_err(|e| anyhow::anyhow!("re-encoded blob: {e}"))?;
    anyhow::ensure!(again.floor() == floor, "the floor did not survive encoding");
    Ok(out)
}

/// `blob` with its weights changed by `edit` (a decision parameter:
/// [`eomap::Weights::with_floor`], [`eomap::Weights::with_tie_margin`]),
/// re-encoded and checked: every other byte's meaning is kept.
pub fn rewrite(
    blob: &[u8],
    edit: impl FnOnce(eomap::Weights<'_>) -> Result<eomap::Weights<'_>, eomap::Error>,
) -> Result<Vec<u8>> {
    let weights = eomap::Weights::parse(blob)
        .and_then(edit)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let layers: Vec<eomap::blob::LayerParams> = (0..eomap::arch::LAYER_COUNT)
        .map(|i| weights.layer(i).map(eomap::blob::LayerParams::from_record))
        .collect::<Option<_>>()
        .context("a layer record is missing")?;
    let out = eomap::blob::encode(&layers, weights.activations());
    eomap::Weights::parse(&out).map_err(|e| anyhow::anyhow!("re-encoded blob: {e}"))?;
    Ok(out)
}
