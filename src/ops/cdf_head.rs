//! The distributional head: a 1x1 convolution to [`BINS`] logits per cell,
//! each through one shared table to a probability, and the map as the step
//! that is best at a trade-off `λ` between missing and aggressiveness.
//!
//! Bin `j` is the log-odds of `Pr(E <= j)`, `E` the cell's earliest arrival
//! in steps. With `c_0 = 0` and `c_k = max(p_0, …, p_(k−1))` (a distribution
//! function never falls; the bins are trained one by one) a prediction
//! `P = k` is late exactly when `E < k`, with probability `c_k`, and costs
//! `T + 1 − k` of aggressiveness. The map is the `k` in `0..=T` that
//! minimises `c_k + λ · (T + 1 − k)`, ties to the earliest step: summed over
//! the cells this is the missing rate plus `λ` times the aggressiveness, so
//! each `λ` gives the best map for its point of the curve when the
//! probabilities are right, and moving `λ` alone moves a model along it.
//!
//! All integers: as in [`super::head`], each bin's accumulator is
//! requantized straight to an index of the table (`clamp(M_j · acc + z, 0,
//! len − 1)`, one `(M_j, shift_j)` per bin, one table for all); the table
//! holds probabilities, never decreasing, so the running maximum is exact.
//! `λ` is `Q24` (`2^24` = 1), and the decision maximises `λ · k − c_k` with
//! `c_k` in `Q24` too (the same argmin): at most `30 · 2^24 + 2^24`, far
//! inside `i32`. The table comes in two formats ([`TableFormat`]): `Q16`
//! entries, one per index (blob versions 5 to 7, read as `Q24` by a shift),
//! or `Q24` entries read at [`INDEX_FRACTION_BITS`] bits finer than the
//! table and interpolated linearly between neighbours (version 8): the
//! index's rounding and the entries' were what moved most of the cells
//! whose costs nearly tie once the activations had 16 bits
//! (`docs/log/2026-12-24-agreement.md`).
//!
//! **Tie margin** `(δ, δ_s)` (`Q24`, blob version 7; 0 before): the map
//! is the *earliest* step `k` whose cost is within `δ + δ_s · (b − k)` of
//! the lowest (step `b`'s), so a cell whose costs nearly tie leans early.
//! The int8 probabilities are a little off the float model's, and where
//! two steps cost about the same that alone decides which wins: `δ` covers
//! those errors between neighbouring steps, and `δ_s`, growing with the
//! distance, the nearly flat cost curves where the error summed over many
//! steps would otherwise move a cell by up to the whole horizon. The cost
//! is bounded: no step is taken whose expected cost exceeds the best by
//! more than the margin. Measured, not proved (`weights/MODEL.md`); at 0
//! the decision is exactly the one before, and a wider margin never makes
//! a cell later.
//!
//! **Prior offsets** (optional, blob version 6): a table `O[k][j]` in each
//! bin's accumulator units. A cell the raster's prior channel reaches at
//! step `k` ([`crate::channel::prior_step`]) adds row `k` to its
//! accumulators before the requantization (saturating, never wrapping).
//! The network's layers would have to build a step function of the prior's
//! value at every bin's threshold; the table gives the head that step, so
//! the network learns a correction to physics (the float model's
//! `prior_offsets`).
//!
//! **Cells at a time.** The fast path computes one cell after another and
//! stops each once no later step can win. With AVX2 on the host, a head of
//! the shipped kind ([`runs_in_lanes`]) runs eight cells at a time instead
//! ([`mac::Mac::head_cells`]), each exactly as the scalar loop would; it
//! took 28 % of a map's time cell by cell and 10 % eight at a time.

use super::{le_i32, mac, ActivationBits};
use crate::error::Error;
use crate::quant::Requantizer;
use fixed::types::U5F3;

/// Bins per cell: one per step of the horizon ([`crate::arch::CDF_BINS`]).
pub const BINS: usize = crate::arch::CDF_BINS;

/// Fewest entries of the probability table.
pub const MIN_TABLE_LEN: usize = super::head::MIN_TABLE_LEN;
/// Most entries of the probability table: a 14-bit index. Finer than the
/// map head's: the map is a decision between steps whose costs are often
/// close, and the index's rounding is what tips most of them (on the
/// 3,000-step offsets model, `docs/log/2026-12-22-model-card.md`). The table stays in flash.
pub const MAX_TABLE_LEN: usize = 1 << 14;

/// Bytes of the prior offsets: `[T][BINS]` little-endian `i32`.
pub const PRIOR_OFFSETS_BYTES: usize = 4 * crate::geometry::T * BINS;

/// Bits of the fraction of a [`TableFormat::Q16`] entry (the largest is 65535).
pub const PROBABILITY_BITS: u32 = 16;
/// Bits of the fraction of the probabilities the decision compares, and of
/// a [`TableFormat::Q24Interpolated`] entry (the largest is `2^24 − 1`).
pub const DECISION_PROBABILITY_BITS: u32 = 24;
/// Bits of an interpolated table's index below the entries: a bin's
/// requantized accumulator is `256 ·` (index − zero point), the entry
/// `index >> 8` and its next neighbour weighted by the low 8 bits.
pub const INDEX_FRACTION_BITS: u32 = 8;

/// How the table's entries are stored and read.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TableFormat {
    /// Little-endian `u16` `Q16` probabilities, one per index (blob versions 5 to 7).
    #[default]
    Q16,
    /// Little-endian `u32` `Q24` probabilities, the index [`INDEX_FRACTION_BITS`]
    /// finer than the entries, interpolated linearly (version 8).
    Q24Interpolated,
}

impl TableFormat {
    /// The format's code in a blob's head record (0 for `Q16`, 1 for `Q24Interpolated`).
    pub const fn code(self) -> i32 {
        match self {
            Self::Q16 => 0,
            Self::Q24Interpolated => 1,
        }
    }

    /// The format of `code`, `None` for one no kernel writes.
    pub const fn from_code(code: i32) -> Option<Self> {
        match code {
            0 => Some(Self::Q16),
            1 => Some(Self::Q24Interpolated),
            _ => None,
        }
    }

    /// Bytes of one entry.
    pub const fn entry_bytes(self) -> usize {
        match self {
            Self::Q16 => 2,
            Self::Q24Interpolated => 4,
        }
    }

    /// The largest entry.
    pub const fn max_entry(self) -> u32 {
        match self {
            Self::Q16 => (1 << PROBABILITY_BITS) - 1,
            Self::Q24Interpolated => (1 << DECISION_PROBABILITY_BITS) - 1,
        }
    }
}
/// Bits of the fraction of the trade-off `λ` (`Q24`).
pub const TRADEOFF_BITS: u32 = 24;
/// The largest trade-off, `λ = 1`: a miss would then cost no more than one
/// step of aggressiveness on one cell, far past any useful point.
pub const MAX_TRADEOFF: i32 = 1 << TRADEOFF_BITS;

/// The largest tie margin, `δ = 1` (`Q24`): a whole probability of a miss,
/// far past any useful lean.
pub const MAX_TIE_MARGIN: i32 = 1 << TRADEOFF_BITS;

/// The tie margin `(δ, δ_s)`, both `Q24`: the map is the earliest step `k`
/// whose cost is within `δ + δ_s · (b − k)` of the lowest, step `b`'s.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TieMargin {
    /// `δ`: the margin between any two steps.
    pub base: i32,
    /// `δ_s`: added for every step the earlier one is earlier.
    pub per_step: i32,
}

impl TieMargin {
    /// No margin: the first of the lowest costs, the decision of blobs before version 7.
    pub const NONE: Self = Self { base: 0, per_step: 0 };

    /// Whether the op accepts it: both parts in `0..=2^24`.
    pub fn is_valid(&self) -> bool {
        (0..=MAX_TIE_MARGIN).contains(&self.base) && (0..=MAX_TIE_MARGIN).contains(&self.per_step)
    }

    /// The margin of real `base` and `per_step` (probabilities, each in
    /// `[0, 1]`) as the op takes it, `round(x · 2^24)`; `None` out of range.
    pub fn from_real(base: f64, per_step: f64) -> Option<Self> {
        let q = |x: f64| {
            (0.0..=1.0)
                .contains(&x)
                .then_some((x * MAX_TIE_MARGIN as f64 + 0.5) as i32)
        };
        Some(Self {
            base: q(base)?, // also NaN
            per_step: q(per_step)?,
        })
    }
}

/// `λ` as the op takes it: `round(λ · 2^24)`, or `None` unless `λ` is in
/// `(0, 1]` and at least one `Q24` unit.
pub fn tradeoff_q24(lambda: f64) -> Option<i32> {
    if !(lambda > 0.0 && lambda <= 1.0) {
        return None; // also NaN
    }
    // Rounds half up: the value is positive, and `as` truncates toward zero.
    let q = (lambda * MAX_TRADEOFF as f64 + 0.5) as i32;
    valid_tradeoff(q).then_some(q)
}

/// Whether `lambda` (`Q24`) is a trade-off the op accepts: `1..=2^24`.
pub fn valid_tradeoff(lambda: i32) -> bool {
    (1..=MAX_TRADEOFF).contains(&lambda)
}

/// Whether `table` is a probability table of `format` the op and the
/// parser accept: a power of two of entries from [`MIN_TABLE_LEN`] to
/// [`MAX_TABLE_LEN`], never decreasing, none above the format's largest.
pub fn valid_table(table: &[u8], format: TableFormat) -> bool {
    let width = format.entry_bytes();
    let len = table.len() / width;
    let entry = |e: &[u8]| entry_of(e).unwrap_or(u32::MAX);
    table.len().is_multiple_of(width)
        && (MIN_TABLE_LEN..=MAX_TABLE_LEN).contains(&len)
        && len.is_power_of_two()
        && table.chunks_exact(width).all(|e| entry(e) <= format.max_entry())
        && table
            .chunks_exact(width)
            .zip(table.chunks_exact(width).skip(1))
            .all(|(a, b)| entry(a) <= entry(b))
}

/// One table entry from its bytes: two (`Q16`) or four (`Q24`), little-endian.
fn entry_of(bytes: &[u8]) -> Option<u32> {
    match *bytes {
        [a, b] => Some(u16::from_le_bytes([a, b]) as u32),
        [a, b, c, d] => Some(u32::from_le_bytes([a, b, c, d])),
        _ => None,
    }
}

/// Parameters of the distributional head.
#[derive(Clone, Copy, Debug)]
pub struct CdfHead<'a> {
    /// Channels of the input.
    pub in_channels: usize,
    /// Zero point of the input.
    pub input_zero_point: i32,
    /// The input's width.
    pub activations: ActivationBits,
    /// Table index of logit 0: bin `j`'s index is `clamp(M_j · acc_j + index_zero_point, 0, len − 1)`.
    pub index_zero_point: i32,
    /// `[BINS][in_channels]` int8 weights.
    pub weights: &'a [u8],
    /// [`BINS`] little-endian `i32` biases.
    pub bias: &'a [u8],
    /// [`BINS`] `(multiplier, shift)` pairs.
    pub requant: &'a [u8],
    /// The probabilities, one per index ([`valid_table`]), stored as `table_format` says.
    pub table: &'a [u8],
    /// How `table` is stored and read.
    pub table_format: TableFormat,
    /// The trade-off `λ`, `Q24` ([`valid_tradeoff`]).
    pub tradeoff: i32,
    /// The tie margin ([`TieMargin::is_valid`]).
    pub tie_margin: TieMargin,
    /// Empty, or [`PRIOR_OFFSETS_BYTES`]: `[T][BINS]` little-endian `i32`
    /// added to the accumulators of a cell the prior reaches at the row's step.
    pub prior_offsets: &'a [u8],
}

impl CdfHead<'_> {
    /// Shapes and the trade-off (not the table's entries): O(1).
    fn check_shapes(&self, input: &[i16], prior: &[i8], out: &[U5F3]) -> Result<(), Error> {
        let width = self.table_format.entry_bytes();
        let len = self.table.len() / width;
        let offsets_ok = match self.prior_offsets.len() {
            0 => true,
            PRIOR_OFFSETS_BYTES => prior.len() == out.len(),
            _ => false,
        };
        let ok = offsets_ok
            && self.weights.len() == BINS * self.in_channels
            && self.bias.len() == 4 * BINS
            && self.requant.len() == 8 * BINS
            && self.table.len().is_multiple_of(width)
            && (MIN_TABLE_LEN..=MAX_TABLE_LEN).contains(&len)
            && len.is_power_of_two()
            && input.len() == self.in_channels * out.len()
            && valid_tradeoff(self.tradeoff)
            && self.tie_margin.is_valid();
        if ok {
            Ok(())
        } else {
            Err(Error::Shape)
        }
    }

    /// Shapes, the table's entries, the inputs' width and the accumulation
    /// bound of every bin: what a caller's own parameters must pass.
    fn check(&self, input: &[i16], prior: &[i8], out: &[U5F3]) -> Result<(), Error> {
        self.check_shapes(input, prior, out)?;
        if !valid_table(self.table, self.table_format) {
            return Err(Error::Shape);
        }
        if !self.activations.holds_all(input) {
            return Err(Error::ActivationRange);
        }
        match crate::quant::first_overflowing_channel(
            self.weights,
            crate::quant::WeightBytes::I8,
            self.in_channels,
            self.bias,
            self.input_zero_point,
            self.activations,
        ) {
            Some(_) => Err(Error::Overflow),
            None => Ok(()),
        }
    }

    /// The `Q24` probability of a bin whose requantized accumulator is
    /// `scaled` (before the index zero point): for a `Q16` table its entry
    /// at `scaled + z` (clamped into the table) times `2^8`; for an
    /// interpolated one, at the fine index `f = scaled + 2^8 z` clamped to
    /// `0..=2^8 (len − 1)`, `e[f >> 8] + ((e[(f >> 8) + 1] − e[f >> 8]) · (f
    /// & 255) + 128) >> 8` (rounding half up; the product is below `2^32`,
    /// entries being at most `2^24 − 1` apart).
    #[inline(always)]
    fn probability(&self, scaled: i32) -> i32 {
        match self.table_format {
            TableFormat::Q16 => {
                let last = (self.table.len() / 2).saturating_sub(1);
                let index = scaled.saturating_add(self.index_zero_point);
                let at = (index.max(0) as usize).min(last) * 2;
                match self.table.get(at..at + 2) {
                    Some(&[a, b]) => {
                        (u16::from_le_bytes([a, b]) as i32) << (DECISION_PROBABILITY_BITS - PROBABILITY_BITS)
                    }
                    _ => 0,
                }
            }
            TableFormat::Q24Interpolated => {
                let last = (self.table.len() / 4).saturating_sub(1) as i32;
                let zero = self.index_zero_point.wrapping_shl(INDEX_FRACTION_BITS);
                // `max` then `min`, not `clamp`: no bound order to assert (a panic path).
                let fine = scaled.saturating_add(zero).max(0).min(last << INDEX_FRACTION_BITS);
                let (at, weight) = ((fine >> INDEX_FRACTION_BITS) as usize, fine as u32 & 0xff);
                // The entry and its neighbour in one read (one `LDRD` on the device);
                // the last entry has none, and there the weight is 0.
                let (low, high) = match self.table.get(4 * at..4 * at + 8) {
                    Some(&[a, b, c, d, e, f, g, h]) => {
                        (u32::from_le_bytes([a, b, c, d]), u32::from_le_bytes([e, f, g, h]))
                    }
                    _ => match self.table.get(4 * at..4 * at + 4) {
                        Some(&[a, b, c, d]) => (u32::from_le_bytes([a, b, c, d]), 0),
                        _ => (0, 0),
                    },
                };
                // `high >= low` in every table the op takes ([`valid_table`]): no wrap.
                let step = high
                    .wrapping_sub(low)
                    .wrapping_mul(weight)
                    .wrapping_add(1 << (INDEX_FRACTION_BITS - 1));
                low.wrapping_add(step >> INDEX_FRACTION_BITS) as i32
            }
        }
    }
}

/// The U5F3 bits of step `k` (at most `T`, so at most [`super::head::MAX_BITS`]).
pub(crate) fn step_bits(k: usize) -> U5F3 {
    U5F3::from_bits((k.min(crate::geometry::T) * 8) as u8)
}

/// Fast path: per cell, the bins one after another, keeping the running
/// maximum and the best step so far (channels-last input). `prior` is the
/// raster's prior plane, one value per cell; only read with prior offsets
/// (without, any slice, empty too).
pub fn cdf_head(p: &CdfHead<'_>, input: &[i16], prior: &[i8], out: &mut [U5F3]) -> Result<(), Error> {
    p.check(input, prior, out)?;
    compute(p, input, prior, out, |_| true);
    Ok(())
}

/// [`cdf_head`] on the cells `decided(cell)` names only; every other cell
/// is 0. Inference passes the cells its raster does not already show
/// occupied, which it sets to 0 anyway
/// ([`crate::model::clear_known_occupied`]): off the road, most of the
/// grid, the bins are never computed.
pub fn cdf_head_where(
    p: &CdfHead<'_>,
    input: &[i16],
    prior: &[i8],
    out: &mut [U5F3],
    decided: impl Fn(usize) -> bool,
) -> Result<(), Error> {
    p.check(input, prior, out)?;
    compute(p, input, prior, out, decided);
    Ok(())
}

/// [`cdf_head_where`] for parameters of a blob [`Weights::parse`](crate::Weights::parse)
/// accepted: the parser has checked the table and the accumulation bounds.
pub(crate) fn cdf_head_of_parsed_blob_where(
    p: &CdfHead<'_>,
    input: &[i16],
    prior: &[i8],
    out: &mut [U5F3],
    decided: impl Fn(usize) -> bool,
) -> Result<(), Error> {
    p.check_shapes(input, prior, out)?;
    compute(p, input, prior, out, decided);
    Ok(())
}

/// The prior offsets row of a cell whose prior value is `value`, if the
/// head has offsets (`OFFSETS`) and the prior reaches the cell (`[BINS]` `i32`s).
#[inline(always)]
fn offsets_row<'a, const OFFSETS: bool>(p: &CdfHead<'a>, value: Option<&i8>) -> Option<&'a [u8]> {
    if !OFFSETS {
        return None;
    }
    let k = crate::channel::prior_step_fast(*value?)?;
    p.prior_offsets.get(4 * BINS * k..4 * BINS * (k + 1))
}

/// `acc` with bin `j`'s offset in `row` added, saturating (`acc` itself
/// without offsets or without a row).
#[inline(always)]
fn with_offset<const OFFSETS: bool>(acc: i32, row: Option<&[u8]>, j: usize) -> i32 {
    match (OFFSETS, row) {
        (true, Some(r)) => acc.saturating_add(le_i32(r, j)),
        _ => acc,
    }
}

fn compute(p: &CdfHead<'_>, input: &[i16], prior: &[i8], out: &mut [U5F3], decided: impl Fn(usize) -> bool) {
    // Eight copies of the loops: without offsets the per-bin addition is
    // compiled out, without a tie margin the scores are not kept, and where
    // the accumulations allow, each bin requantizes its doubled accumulation
    // without a left-shift branch or a remainder test, so a blob pays only
    // for what it has.
    let lean = p.tie_margin != TieMargin::NONE;
    let right = doubled_applies(p);
    let (i, o) = (input, out);
    match (p.prior_offsets.is_empty(), lean, right) {
        (true, false, false) => compute_with::<false, false, false>(p, i, prior, o, decided),
        (true, true, false) => compute_with::<false, true, false>(p, i, prior, o, decided),
        (false, false, false) => compute_with::<true, false, false>(p, i, prior, o, decided),
        (false, true, false) => compute_with::<true, true, false>(p, i, prior, o, decided),
        (true, false, true) => compute_with::<false, false, true>(p, i, prior, o, decided),
        (true, true, true) => compute_with::<false, true, true>(p, i, prior, o, decided),
        (false, false, true) => compute_with::<true, false, true>(p, i, prior, o, decided),
        (false, true, true) => compute_with::<true, true, true>(p, i, prior, o, decided),
    }
}

/// Every bin's accumulation (its prior offset added) below 2^30 and no bin
/// shifting left: then each requantizes its doubled accumulation
/// (`quant::Doubled`, one `SMMULR` on the Cortex-M7). A pass over the 240
/// weights and the offsets, once per call.
fn doubled_applies(p: &CdfHead<'_>) -> bool {
    let largest_offset = p
        .prior_offsets
        .chunks_exact(4)
        .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]).unsigned_abs())
        .max()
        .unwrap_or(0);
    let largest_accumulation = crate::quant::largest_accumulation_bound(
        p.weights,
        crate::quant::WeightBytes::I8,
        p.in_channels,
        p.bias,
        p.input_zero_point,
        p.activations,
    );
    largest_accumulation.saturating_add(u128::from(largest_offset)) < crate::quant::HALF_RANGE
        && (0..BINS).all(|j| Requantizer::new(le_i32(p.requant, 2 * j), le_i32(p.requant, 2 * j + 1)).takes_doubled())
}

/// Whether [`cdf_head`] takes this head's cells several at a time where
/// the target can (AVX2 on the host: eight): the spec's 8 channels, an
/// interpolated `Q24` table, every bin's accumulation (its prior offset
/// added) below `2^30` with no bin shifting left, and an index zero point
/// within `2^22`. Every other head runs cell by cell, to the same result.
pub fn runs_in_lanes(p: &CdfHead<'_>) -> bool {
    lanes_fine_zero(p, doubled_applies(p)).is_some()
}

/// `index_zero_point · 2^8` where the lanes take the head (see
/// [`runs_in_lanes`]; `doubled`: every bin on its doubled accumulation).
fn lanes_fine_zero(p: &CdfHead<'_>, doubled: bool) -> Option<i32> {
    let fine_zero = p.index_zero_point.checked_mul(1 << INDEX_FRACTION_BITS)?;
    let takes = doubled
        && p.in_channels == 8
        && p.table_format == TableFormat::Q24Interpolated
        && fine_zero.unsigned_abs() < 1 << 30;
    takes.then_some(fine_zero)
}

/// A bin's requantization: on its doubled accumulation
/// ([`crate::quant::Doubled`]) where `DOUBLED` (every accumulation below
/// `2^30` and every bin [taking doubled inputs](Requantizer::takes_doubled),
/// so the two agree on every accumulation), else [`Requantizer::apply`].
#[inline(always)]
fn requantized<const DOUBLED: bool>(r: &Requantizer, doubled: &crate::quant::Doubled, x: i32) -> i32 {
    if DOUBLED {
        doubled.apply(x.wrapping_shl(1))
    } else {
        r.apply(x)
    }
}

/// [`compute`] with (`OFFSETS`) or without the prior offsets, with
/// (`LEAN`) or without the tie margin, with (`DOUBLED`) requantizations of
/// doubled accumulations ([`requantized`]).
#[inline(always)]
fn compute_with<const OFFSETS: bool, const LEAN: bool, const DOUBLED: bool>(
    p: &CdfHead<'_>,
    input: &[i16],
    prior: &[i8],
    out: &mut [U5F3],
    decided: impl Fn(usize) -> bool,
) {
    let channels = p.in_channels.max(1); // `check` holds; `.max(1)` lets the compiler see no panic
                                         // Per bin: the bias with the zero point folded in, and its requantizer.
    let mut bias = [0i32; BINS];
    let mut requant = [Requantizer::new(0, 0); BINS];
    for (j, (b, r)) in bias.iter_mut().zip(requant.iter_mut()).enumerate() {
        let weights = p.weights.get(j * channels..(j + 1) * channels).unwrap_or(&[]);
        let weight_sum = weights.iter().fold(0i32, |s, &w| s.wrapping_add(w as i8 as i32));
        *b = le_i32(p.bias, j).wrapping_sub(p.input_zero_point.wrapping_mul(weight_sum));
        *r = Requantizer::new(le_i32(p.requant, 2 * j), le_i32(p.requant, 2 * j + 1));
    }
    let doubled = requant.map(|r| r.doubled());
    // The spec's head reads 8 channels: each bin one `mac::dot8_words` (four
    // `SMLAD`s on the Cortex-M7) of the pixel's and the bin's packed pairs.
    if channels == 8 {
        let mut w = [[0u32; 4]; BINS];
        for (j, row) in w.iter_mut().enumerate() {
            let weight = |c: usize| p.weights.get(j * 8 + c).map_or(0, |&w| w as i8 as i16);
            for (k, word) in row.iter_mut().enumerate() {
                *word = mac::pack_pair(weight(2 * k), weight(2 * k + 1));
            }
        }
        // Where the target computes several cells' bins at a time (AVX2 on
        // the host), it takes the first cells, in whole groups.
        let lanes = mac::HEAD_LANES
            .then(|| Lanes::new::<DOUBLED>(p, &w, &bias, &doubled))
            .flatten();
        let done = match lanes {
            Some(lanes) => mac::with_vector_extensions(HeadKernel {
                lanes: &lanes,
                input,
                prior,
                out: &mut *out,
                decided: &decided,
            }),
            None => 0,
        };
        let cells = out.iter_mut().zip(input.chunks_exact(8)).enumerate().skip(done);
        for (cell, (o, pixel)) in cells {
            if !decided(cell) {
                *o = U5F3::ZERO;
                continue;
            }
            let value = |c: usize| pixel.get(c).copied().unwrap_or(0);
            let x: [u32; 4] = core::array::from_fn(|k| mac::pack_pair(value(2 * k), value(2 * k + 1)));
            let row = offsets_row::<OFFSETS>(p, prior.get(cell));
            *o = decide::<LEAN>(p, |j| {
                let acc = mac::dot8_words(&x, &w[j], bias[j]);
                requantized::<DOUBLED>(&requant[j], &doubled[j], with_offset::<OFFSETS>(acc, row, j))
            });
        }
        return;
    }
    for (cell, (o, pixel)) in out.iter_mut().zip(input.chunks_exact(channels)).enumerate() {
        if !decided(cell) {
            *o = U5F3::ZERO;
            continue;
        }
        let row = offsets_row::<OFFSETS>(p, prior.get(cell));
        *o = decide::<LEAN>(p, |j| {
            let weights = p.weights.get(j * channels..(j + 1) * channels).unwrap_or(&[]);
            let acc = pixel.iter().zip(weights).fold(bias[j], |acc, (&v, &w)| {
                acc.wrapping_add((w as i8 as i32).wrapping_mul(v as i32))
            });
            requantized::<DOUBLED>(&requant[j], &doubled[j], with_offset::<OFFSETS>(acc, row, j))
        });
    }
}

/// The head's parameters for a target that computes the bins of several
/// cells at a time ([`mac::Mac::head_cells`]), decoded once per call. Only
/// for what that path does exactly as the scalar loop: the spec's 8
/// channels, an interpolated `Q24` table, every bin on its doubled
/// accumulation (`DOUBLED`: each accumulation, its prior offset added,
/// below `2^30`, so the offsets' saturating addition never saturates), and
/// an index zero point within `2^22` (`scaled + 2^8 z` cannot saturate).
/// Made only here; read by the vector back ends (none on the Cortex-M7).
#[cfg_attr(not(all(feature = "std", target_arch = "x86_64")), allow(dead_code))]
pub struct Lanes<'a> {
    /// Per bin, the 8 channels' weights as four packed pairs.
    pub(crate) weights: &'a [[u32; 4]; BINS],
    /// Per bin, the bias with the input zero point folded in.
    pub(crate) bias: &'a [i32; BINS],
    /// Per bin, [`crate::quant::Doubled::parts`].
    pub(crate) requant: [(i32, i32, i32, u32); BINS],
    /// `[T + 1][BINS]` prior offsets, row `T` zeros (the cells no prior
    /// step reaches), if the head has offsets.
    pub(crate) offsets: Option<[i32; (crate::geometry::T + 1) * BINS]>,
    /// The table: little-endian `u32` entries.
    pub(crate) table: &'a [u8],
    /// `index_zero_point · 2^8`.
    pub(crate) fine_zero: i32,
    pub(crate) tradeoff: i32,
    pub(crate) tie_margin: TieMargin,
}

impl<'a> Lanes<'a> {
    fn new<const DOUBLED: bool>(
        p: &CdfHead<'a>,
        weights: &'a [[u32; 4]; BINS],
        bias: &'a [i32; BINS],
        doubled: &[crate::quant::Doubled; BINS],
    ) -> Option<Self> {
        let fine_zero = lanes_fine_zero(p, DOUBLED)?;
        let offsets = (!p.prior_offsets.is_empty()).then(|| {
            let mut rows = [0i32; (crate::geometry::T + 1) * BINS];
            for (o, b) in rows.iter_mut().zip(p.prior_offsets.chunks_exact(4)) {
                *o = i32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            }
            rows
        });
        Some(Self {
            weights,
            bias,
            requant: doubled.map(|d| d.parts()),
            offsets,
            table: p.table,
            fine_zero,
            tradeoff: p.tradeoff,
            tie_margin: p.tie_margin,
        })
    }

    /// The row of [`Lanes::offsets`] of a cell whose prior value is `value`
    /// (`T` where no step reaches it, as [`offsets_row`] reads no row).
    #[cfg_attr(not(all(feature = "std", target_arch = "x86_64")), allow(dead_code))]
    pub(crate) fn offsets_row(&self, value: i8) -> usize {
        crate::channel::prior_step_fast(value)
            .filter(|&k| k < crate::geometry::T)
            .unwrap_or(crate::geometry::T)
    }
}

/// The vector path of [`compute_with`]: [`mac::Mac::head_cells`] under
/// [`mac::with_vector_extensions`].
struct HeadKernel<'k, 'a, F: Fn(usize) -> bool> {
    lanes: &'k Lanes<'a>,
    input: &'k [i16],
    prior: &'k [i8],
    out: &'k mut [U5F3],
    decided: &'k F,
}

impl<F: Fn(usize) -> bool> mac::Kernel for HeadKernel<'_, '_, F> {
    type Output = usize;
    #[inline(always)]
    fn run<M: mac::Mac>(self) -> usize {
        M::head_cells(self.lanes, self.input, self.prior, self.out, self.decided)
    }
}

/// The best step of one cell, from each bin's requantized accumulator
/// (`scaled(j)`, before the index zero point).
///
/// Scores `λ · k − c_k` (`Q24`: the negated cost, up to a constant) and
/// keeps the best. Stops as soon as no later step can win: `c` never
/// falls, so no step after `k` scores more than `λ · T − c_k`, and a
/// tie goes to the earlier step. Cells that fill early (near a vehicle)
/// stop after a few bins, with the same answer as the full loop. With a
/// tie margin the map is then the first step `k` scoring at least
/// `best − δ − δ_s · (b − k)`: never after the best `b`, so among the
/// steps already scored; without (`LEAN` false: a margin of 0) the scores
/// are not kept.
#[inline(always)]
fn decide<const LEAN: bool>(p: &CdfHead<'_>, mut scaled: impl FnMut(usize) -> i32) -> U5F3 {
    let ceiling = p.tradeoff.wrapping_mul(BINS as i32);
    let (mut c, mut best, mut best_k) = (0i32, 0i32, 0usize);
    // `scores[k]`: step `k`'s score; step 0 scores 0.
    let mut scores = [0i32; BINS + 1];
    for j in 0..BINS {
        c = c.max(p.probability(scaled(j)));
        let k = j + 1;
        let score = p.tradeoff.wrapping_mul(k as i32).wrapping_sub(c);
        if LEAN {
            if let Some(s) = scores.get_mut(k) {
                *s = score;
            }
        }
        if score > best {
            best = score;
            best_k = k;
        }
        if ceiling.wrapping_sub(c) <= best {
            break;
        }
    }
    if !LEAN {
        return step_bits(best_k);
    }
    step_bits(lean_early(&scores, best, best_k, p.tie_margin))
}

/// The first step `k <= b` whose score (`scores[k]`) is at least
/// `best − δ − δ_s · (b − k)`, `b` (`best_k`) the best step and `best` its
/// score: the tie margin's lean.
#[inline(always)]
fn lean_early(scores: &[i32; BINS + 1], best: i32, best_k: usize, margin: TieMargin) -> usize {
    // `0 <= best <= λ · T < 2^29`, `δ, δ_s <= 2^24` and `b − k <= 30`: the
    // threshold stays above `−2^29`, no wrap.
    let least = |k: usize| {
        let steps = best_k.saturating_sub(k) as i32;
        best.wrapping_sub(margin.base)
            .wrapping_sub(margin.per_step.wrapping_mul(steps))
    };
    let lean = scores
        .iter()
        .take(best_k + 1)
        .enumerate()
        .find(|&(k, &s)| s >= least(k));
    lean.map_or(best_k, |(k, _)| k)
}

/// One cell's distribution as the decision reads it: `c_k` (`Q24`) for
/// `k` = 1..=[`BINS`], the running maximum of its bins' probabilities
/// (`c_0` = 0), from the cell's input `pixel` (`in_channels` values) and
/// its prior value (read only with prior offsets). With [`decide_from`]
/// it gives the step [`cdf_head`] gives: for tools that read one cell at
/// many decisions without computing its bins again. The reference's own
/// bins: plain `i64` accumulation and the reference requantization
/// ([`cdf_head_reference`] reads every cell through it). `None` for a
/// `pixel` of another length; the parameters as [`cdf_head_reference`]
/// checks them.
pub fn cell_distribution(p: &CdfHead<'_>, pixel: &[i16], prior: Option<&i8>) -> Option<[i32; BINS]> {
    if pixel.len() != p.in_channels {
        return None;
    }
    let step = match p.prior_offsets.is_empty() {
        true => None,
        false => prior.and_then(|&v| crate::channel::prior_step(v)),
    };
    let mut c = [0i32; BINS];
    let mut running = 0i32;
    for (j, slot) in c.iter_mut().enumerate() {
        let mut acc = le_i32(p.bias, j) as i64;
        for (ch, &x) in pixel.iter().enumerate() {
            let w = p.weights.get(j * p.in_channels + ch).map_or(0, |&w| w as i8 as i64);
            acc += w * (x as i64 - p.input_zero_point as i64);
        }
        if let Some(k) = step {
            acc += le_i32(p.prior_offsets, k * BINS + j) as i64;
        }
        let acc = acc.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
        let scaled = crate::quant::reference::multiply_by_quantized_multiplier(
            acc,
            le_i32(p.requant, 2 * j),
            le_i32(p.requant, 2 * j + 1),
        );
        running = running.max(reference_probability(p, scaled));
        *slot = running;
    }
    Some(c)
}

/// [`CdfHead::probability`] by its definition, in `i64`: the entry at the
/// clamped index (`Q16` times `2^8`), or the two entries around the clamped
/// fine index weighted by its low bits, rounded half up.
fn reference_probability(p: &CdfHead<'_>, scaled: i32) -> i32 {
    let width = p.table_format.entry_bytes();
    let last = (p.table.len() / width) as i64 - 1;
    let entry = |i: i64| -> i64 {
        let at = i.max(0).min(last.max(0)) as usize * width;
        p.table.get(at..at + width).and_then(entry_of).map_or(0, i64::from)
    };
    let zero = p.index_zero_point as i64;
    let q24 = match p.table_format {
        TableFormat::Q16 => entry(scaled as i64 + zero) << (DECISION_PROBABILITY_BITS - PROBABILITY_BITS),
        TableFormat::Q24Interpolated => {
            let one = 1i64 << INDEX_FRACTION_BITS;
            let fine = (scaled as i64 + zero * one).max(0).min(last.max(0) * one);
            let (i, weight) = (fine / one, fine % one);
            let (low, high) = (entry(i), entry(i + 1));
            low + ((high - low) * weight + one / 2) / one
        }
    };
    q24 as i32
}

/// The step of a cell whose distribution is `c` ([`cell_distribution`])
/// at trade-off `tradeoff` and tie margin `tie_margin`: the fast path's rule
/// on the whole of `c` (its early stop never changes the step).
pub fn decide_from(c: &[i32; BINS], tradeoff: i32, tie_margin: TieMargin) -> U5F3 {
    let mut scores = [0i32; BINS + 1];
    let (mut best, mut best_k) = (0i32, 0usize);
    for (j, &ck) in c.iter().enumerate() {
        let k = j + 1;
        let score = tradeoff.wrapping_mul(k as i32).wrapping_sub(ck);
        if let Some(s) = scores.get_mut(k) {
            *s = score;
        }
        if score > best {
            (best, best_k) = (score, k);
        }
    }
    step_bits(lean_early(&scores, best, best_k, tie_margin))
}

/// Reference: one cell at a time, `i64` accumulation, the prior's step
/// found by search ([`crate::channel::prior_step`]) and its offset added
/// then clamped to `i32`, every `c_k` first ([`cell_distribution`]), then the cost
/// `c_k + λ · (T + 1 − k)` of every step, the lowest (the first of
/// equals, `b`), and the first step `k` within `δ + δ_s · (b − k)` of it.
pub fn cdf_head_reference(p: &CdfHead<'_>, input: &[i16], prior: &[i8], out: &mut [U5F3]) -> Result<(), Error> {
    p.check(input, prior, out)?;
    for (cell, o) in out.iter_mut().enumerate() {
        let pixel = input.get(cell * p.in_channels..(cell + 1) * p.in_channels);
        let bins = pixel
            .and_then(|x| cell_distribution(p, x, prior.get(cell)))
            .ok_or(Error::Shape)?;
        // `c[0] = 0`: step 0 is never late.
        let c: [i64; BINS + 1] = core::array::from_fn(|k| k.checked_sub(1).map_or(0, |j| bins[j] as i64));
        // Cost in Q24: c_k + λ · (T + 1 − k); the first of the lowest wins.
        let cost = |k: usize| c[k] + p.tradeoff as i64 * (BINS + 1 - k) as i64;
        let best = (0..=BINS).fold(0, |best, k| if cost(k) < cost(best) { k } else { best });
        let margin = |k: usize| p.tie_margin.base as i64 + p.tie_margin.per_step as i64 * (best - k) as i64;
        let lean = (0..=best).find(|&k| cost(k) <= cost(best) + margin(k));
        *o = step_bits(lean.unwrap_or(best));
    }
    Ok(())
}
