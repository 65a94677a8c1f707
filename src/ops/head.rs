//! The head: a 1x1 convolution to one channel, then `min(31 · sigmoid, T)`
//! through a table from the logit to the `U5F3` bits of the EOM.
//!
//! The logit is never an activation: the convolution's `i32`
//! accumulator is requantized straight to a table index of up to 12 bits
//! (`clamp(M · acc + z, 0, len − 1)`). An int8 logit would cost half a step
//! where `31 · sigmoid` is steepest (7.75 steps per logit at its centre, so
//! one of 256 codes over the useful logit range is about half a step); a
//! 4096-entry table puts an index at about 1/7 of a `U5F3` code.
//!
//! The table is built by the quantizer (`floor(8 · min(31 · sigmoid(x), T)) / 8`
//! at the lowest logit `x` each index stands for) and stored in the blob,
//! so no transcendental function runs on the device.

use super::{le_i32, ActivationBits};
use crate::error::Error;
use crate::quant::Requantizer;
use fixed::types::U5F3;

/// The head's sigmoid scale in steps, `T + 1` as in the paper's own code
/// (`31 · sigmoid`), clamped to `T`: with `T · sigmoid` the output never
/// reaches `T`, so no cell could ever be predicted free and every drivable
/// cell would count as "predicted occupied" in the unseen recall.
pub const HEAD_SCALE: f32 = (crate::geometry::T + 1) as f32;

/// Largest `U5F3` bit pattern a table may hold: `T = 30` steps.
pub const MAX_BITS: u8 = (crate::geometry::T * 8) as u8;

/// Fewest entries of a head table (an int8 index, as format version 2 had).
pub const MIN_TABLE_LEN: usize = 256;
/// Most entries of a head table: a 12-bit index.
pub const MAX_TABLE_LEN: usize = 4096;

/// A table entry moved `offset` eighths of a step earlier (later if
/// negative): "occupied now" (0) and "free for the whole horizon"
/// ([`MAX_BITS`]) stay, every other entry stays between 1/8 step and `T`.
/// The one rule for the quantizer's head offset and the host's operating
/// curves, so an offset map is exactly the map of an offset table.
pub fn offset_entry(bits: u8, offset: i16) -> u8 {
    if bits == 0 || bits >= MAX_BITS {
        bits
    } else {
        (bits as i16 - offset).clamp(1, MAX_BITS as i16) as u8
    }
}

/// Whether `table` is a head table the op and the parser accept: a power of
/// two of entries from [`MIN_TABLE_LEN`] to [`MAX_TABLE_LEN`], each at most
/// [`MAX_BITS`], never decreasing (the map is monotone in the logit).
pub fn valid_table(table: &[u8]) -> bool {
    (MIN_TABLE_LEN..=MAX_TABLE_LEN).contains(&table.len())
        && table.len().is_power_of_two()
        && table.iter().all(|&b| b <= MAX_BITS)
        && table.windows(2).all(|pair| pair[0] <= pair[1])
}

/// Parameters of the head.
#[derive(Clone, Copy, Debug)]
pub struct Head<'a> {
    /// Channels of the input.
    pub in_channels: usize,
    /// Zero point of the input.
    pub input_zero_point: i32,
    /// The input's width.
    pub activations: ActivationBits,
    /// Table index of logit 0: the index is `clamp(M · acc + index_zero_point, 0, len − 1)`.
    pub index_zero_point: i32,
    /// `in_channels` int8 weights.
    pub weights: &'a [u8],
    /// One little-endian `i32` bias.
    pub bias: &'a [u8],
    /// One `(multiplier, shift)` pair.
    pub requant: &'a [u8],
    /// `U5F3` bit patterns, one per index ([`valid_table`]).
    pub table: &'a [u8],
}

impl Head<'_> {
    /// Shapes only (the table's length, not its entries): O(1).
    fn check_shapes(&self, input: &[i16], out: &[U5F3]) -> Result<(), Error> {
        let len = self.table.len();
        let ok = self.weights.len() == self.in_channels
            && self.bias.len() == 4
            && self.requant.len() == 8
            && (MIN_TABLE_LEN..=MAX_TABLE_LEN).contains(&len)
            && len.is_power_of_two()
            && input.len() == self.in_channels * out.len();
        if ok {
            Ok(())
        } else {
            Err(Error::Shape)
        }
    }

    fn logit_to_bits(&self, requant: &Requantizer, acc: i32) -> u8 {
        // `max` and `min`, not `clamp`: `clamp` panics on an empty range, and
        // the compiler cannot see here that the table is never empty.
        let index = requant.apply(acc).saturating_add(self.index_zero_point).max(0) as usize;
        let last = self.table.len().saturating_sub(1);
        self.table.get(index.min(last)).copied().unwrap_or(0)
    }

    /// Shapes, table entries ([`valid_table`]), the inputs' width and the
    /// accumulation bound: what a caller's own parameters must pass.
    fn check(&self, input: &[i16], out: &[U5F3]) -> Result<(), Error> {
        self.check_shapes(input, out)?;
        if !valid_table(self.table) {
            return Err(Error::Shape);
        }
        if !self.activations.holds_all(input) {
            return Err(Error::ActivationRange);
        }
        // `Σ w · (v − z) = Σ w · v − z · Σ w`: the zero point joins the bias
        // once the worst case is known to fit (then no wrapping add wraps).
        let layout = crate::quant::WeightBytes::I8;
        match crate::quant::first_overflowing_channel(
            self.weights,
            layout,
            self.in_channels,
            self.bias,
            self.input_zero_point,
            self.activations,
        ) {
            Some(_) => Err(Error::Overflow),
            None => Ok(()),
        }
    }
}

/// Fast path: one dot product over each pixel's contiguous channels (channels-last).
pub fn head(p: &Head<'_>, input: &[i16], out: &mut [U5F3]) -> Result<(), Error> {
    p.check(input, out)?;
    compute(p, input, out);
    Ok(())
}

/// [`head`] for parameters of a blob [`Weights::parse`](crate::Weights::parse)
/// accepted: the parser has checked the table's entries and the
/// accumulation bound, so they are not checked again on every call (on the
/// Cortex-M7 a pass over a 4096-entry table cost 85 k instructions per
/// inference).
pub(crate) fn head_of_parsed_blob(p: &Head<'_>, input: &[i16], out: &mut [U5F3]) -> Result<(), Error> {
    p.check_shapes(input, out)?;
    compute(p, input, out);
    Ok(())
}

fn compute(p: &Head<'_>, input: &[i16], out: &mut [U5F3]) {
    let weight_sum = p.weights.iter().fold(0i32, |s, &w| s.wrapping_add(w as i8 as i32));
    let bias = le_i32(p.bias, 0).wrapping_sub(p.input_zero_point.wrapping_mul(weight_sum));
    let requant = Requantizer::new(le_i32(p.requant, 0), le_i32(p.requant, 1));
    // The spec's head reads 8 channels: a fixed-size dot product the compiler unrolls.
    if let Ok(w) = <&[u8; 8]>::try_from(p.weights) {
        let w = w.map(|w| w as i8 as i32);
        for (o, pixel) in out.iter_mut().zip(input.chunks_exact(8)) {
            let acc = pixel
                .iter()
                .zip(&w)
                .fold(bias, |acc, (&v, &w)| acc.wrapping_add(w.wrapping_mul(v as i32)));
            *o = U5F3::from_bits(p.logit_to_bits(&requant, acc));
        }
        return;
    }
    let channels = p.in_channels.max(1); // `check` holds; `.max(1)` lets the compiler see no panic
    for (o, pixel) in out.iter_mut().zip(input.chunks_exact(channels)) {
        let acc = pixel.iter().zip(p.weights).fold(bias, |acc, (&v, &w)| {
            acc.wrapping_add((w as i8 as i32).wrapping_mul(v as i32))
        });
        *o = U5F3::from_bits(p.logit_to_bits(&requant, acc));
    }
}

/// Reference: one cell at a time, `i64` accumulation.
pub fn head_reference(p: &Head<'_>, input: &[i16], out: &mut [U5F3]) -> Result<(), Error> {
    p.check(input, out)?;
    let cells = out.len();
    for cell in 0..cells {
        let mut acc = le_i32(p.bias, 0) as i64;
        for c in 0..p.in_channels {
            acc += (p.weights[c] as i8 as i64) * (input[cell * p.in_channels + c] as i64 - p.input_zero_point as i64);
        }
        let scaled = crate::quant::reference::multiply_by_quantized_multiplier(
            acc as i32,
            le_i32(p.requant, 0),
            le_i32(p.requant, 1),
        );
        let index = (scaled as i64 + p.index_zero_point as i64).clamp(0, p.table.len() as i64 - 1);
        out[cell] = U5F3::from_bits(p.table[index as usize]);
    }
    Ok(())
}
