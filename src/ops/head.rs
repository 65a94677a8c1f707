//! The head: a 1x1 convolution to one channel, then `min(31 · sigmoid, T)`
//! through a 256-entry table from the int8 logit to the `U5F3` bits of the EOM.
//!
//! The table is built by the quantizer (`floor(8 · min(31 · sigmoid(x), T)) / 8`
//! for the real value `x` of every int8 code) and stored in the blob, so no
//! transcendental function runs on the device.

use super::le_i32;
use crate::quant::Requantizer;
use crate::Error;
use fixed::types::U5F3;

/// The head's sigmoid scale in steps, `T + 1` as in the paper's own code
/// (`31 · sigmoid`), clamped to `T`: with `T · sigmoid` the output never
/// reaches `T`, so no cell could ever be predicted free and every drivable
/// cell would count as "predicted occupied" in the unseen recall.
pub const HEAD_SCALE: f32 = (crate::geometry::T + 1) as f32;

/// Largest `U5F3` bit pattern a table may hold: `T = 30` steps.
pub const MAX_BITS: u8 = (crate::geometry::T * 8) as u8;

/// Parameters of the head.
#[derive(Clone, Copy, Debug)]
pub struct Head<'a> {
    /// Channels of the input.
    pub in_channels: usize,
    /// Zero point of the input.
    pub input_zero_point: i32,
    /// Zero point of the int8 logit.
    pub output_zero_point: i32,
    /// `in_channels` int8 weights.
    pub weights: &'a [u8],
    /// One little-endian `i32` bias.
    pub bias: &'a [u8],
    /// One `(multiplier, shift)` pair.
    pub requant: &'a [u8],
    /// 256 `U5F3` bit patterns, indexed by `logit + 128`.
    pub table: &'a [u8],
}

impl Head<'_> {
    fn check(&self, input: &[i8], out: &[U5F3]) -> Result<(), Error> {
        let ok = self.weights.len() == self.in_channels
            && self.bias.len() == 4
            && self.requant.len() == 8
            && self.table.len() == 256
            && self.table.iter().all(|&b| b <= MAX_BITS)
            && input.len() == self.in_channels * out.len();
        if ok {
            Ok(())
        } else {
            Err(Error::Shape)
        }
    }

    fn logit_to_bits(&self, requant: &Requantizer, acc: i32) -> u8 {
        let q = requant.to_i8(acc, self.output_zero_point, -128, 127);
        self.table.get((q as i32 + 128) as usize).copied().unwrap_or(0)
    }
}

/// Fast path: one dot product over each pixel's contiguous channels (channels-last).
pub fn head(p: &Head<'_>, input: &[i8], out: &mut [U5F3]) -> Result<(), Error> {
    p.check(input, out)?;
    // `Σ w · (v − z) = Σ w · v − z · Σ w`: the zero point joins the bias,
    // once the worst case is known to fit (then no wrapping add below wraps).
    let layout = crate::quant::WeightBytes::I8;
    if crate::quant::first_overflowing_channel(p.weights, layout, p.in_channels, p.bias, p.input_zero_point).is_some() {
        return Err(Error::Overflow);
    }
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
                .fold(bias, |acc, (&v, &w)| acc.wrapping_add(w * v as i32));
            *o = U5F3::from_bits(p.logit_to_bits(&requant, acc));
        }
        return Ok(());
    }
    let channels = p.in_channels.max(1); // `check` holds; `.max(1)` lets the compiler see no panic
    for (o, pixel) in out.iter_mut().zip(input.chunks_exact(channels)) {
        let acc = pixel
            .iter()
            .zip(p.weights)
            .fold(bias, |acc, (&v, &w)| acc.wrapping_add(w as i8 as i32 * v as i32));
        *o = U5F3::from_bits(p.logit_to_bits(&requant, acc));
    }
    Ok(())
}

/// Reference: one cell at a time, `i64` accumulation.
pub fn head_reference(p: &Head<'_>, input: &[i8], out: &mut [U5F3]) -> Result<(), Error> {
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
        let q = (scaled as i64 + p.output_zero_point as i64).clamp(-128, 127);
        out[cell] = U5F3::from_bits(p.table[(q + 128) as usize]);
    }
    Ok(())
}
