//! The unseen-aware self-attention unit, integer only.
//!
//! K and Q are two convolution branches over the bottleneck features F. At
//! each position `p` the logit is `l_p = Σ_c K_c,p · Q_c,p`; the weights are
//! `W = softmax over all positions of l`; the output is `F' = W ⊙ F + F`,
//! `W` broadcast over channels. Tensors are channels-last.
//!
//! ## Softmax without floats and without overflow
//! TFLite Micro's int8 softmax sums exponentials in Q12.19 and overflows
//! once that sum reaches 512, and int8 probabilities flush everything below
//! 1/256 to zero: both break a softmax over hundreds of positions. Here:
//!
//! 1. `d_p = max(l) - l_p >= 0` in `i32`: exact up to 13 bits of
//!    activations; wider, each logit is summed in `i64` and shifted right
//!    by [`logit_shift`] (rounding) into the range of 13 bits;
//! 2. `index_p = round(d_p · scale_K · scale_Q / step)` through a Q31
//!    requantization, clamped to the table: the logit gap in units of `step`;
//! 3. `e_p = table[index_p] = round(2^16 · exp(-index_p · step))`, a table
//!    the quantizer stores in the blob (`e_0 = 2^16`);
//! 4. `W_p = round(2^15 · e_p / Σ e)` in `u32`: `Σ e <= positions · 2^16`
//!    cannot overflow for up to 2^15 positions, and `W` keeps 15 bits.
//!
//! **Error bound** (tested against an `f64` softmax): with the quantizer's
//! `step = 1/64` nat, the gap is off by at most half a step, so each `e_p` is
//! within `exp(1/128) - 1 < 0.8 %` plus half a table unit, and
//! `|W_p - W_p,exact| <= 0.02 · W_p,exact + 4 / 2^15`.
//!
//! The gate then needs no division: `(F - z_F) · (2^15 + W_p)` fits in `i32`
//! up to 13 bits (wider, it is formed in `i64` and shifted right by
//! [`gate_shift`] with rounding) and one requantization (`scale_F /
//! (2^(15 − gate_shift) · scale_out)`) gives `F'`.

use super::{le_u32, mac, ActivationBits};
use crate::error::Error;
use crate::quant::Requantizer;

/// `W` is held with this many fractional bits (`1.0 = 2^15`).
pub const WEIGHT_BITS: u32 = 15;
/// Value of `e_0` in the exponential table.
pub const TABLE_ONE: u32 = 1 << 16;
/// Most entries an exponential table may hold.
pub const MAX_TABLE_LEN: usize = 4096;
/// Most channels K and Q may have: with inputs of at most 13 bits each
/// logit term is at most `8192²` in magnitude, and the gap `max(l) − l_p`
/// twice a logit, so `2 · channels · 8192² <= i32::MAX` keeps both in `i32`
/// (15 channels); wider inputs are summed in `i64` and shifted back into
/// the same bound ([`logit_shift`]).
pub const MAX_CHANNELS: usize = {
    let span = 2 * ActivationBits::new(13).expect("13 bits").magnitude() as usize;
    (i32::MAX as usize) / (2 * span * span)
};

/// Bits each logit is shifted right by (rounding half up) for activations
/// of `bits`: `2 (bits − 13)` above 13 bits, so that a logit of
/// [`MAX_CHANNELS`] terms, each below `2^(2 bits)`, comes back within the
/// `i32` range of 13 bits; 0 up to 13 (exact, as before). The quantizer
/// scales the index requantization by `2^shift` to match. At 16 bits the
/// shift drops 6 bits of a logit: at the shipped scales a millionth of a
/// nat, against the table's step of 1/64.
pub const fn logit_shift(bits: ActivationBits) -> u32 {
    2 * bits.bits().saturating_sub(13)
}

/// Bits the gate's product `(F − z) · (2^15 + W)` is shifted right by
/// (rounding half up) for activations of `bits`: `bits − 13` above 13
/// bits, so that the product, below `2^bits · 2^17`, comes back within
/// `2^30`; 0 up to 13 (the product exact in `i32`, as before). The
/// quantizer divides the gate's requantization by `2^(15 − shift)` to
/// match: the shift drops at most half a unit of `2^shift` of a product
/// that the requantization then divides by about `2^15`.
pub const fn gate_shift(bits: ActivationBits) -> u32 {
    bits.bits().saturating_sub(13)
}

/// `centred · (2^15 + w)` shifted right by `shift` with rounding (half
/// up), `|centred| <= 2^16`: the gate's product ([`gate_shift`]); in `i32`
/// and exact at `shift` 0.
#[inline(always)]
fn gated(centred: i32, w: u16, shift: u32) -> i32 {
    let gain = (1 << WEIGHT_BITS) + w as i32;
    if shift == 0 {
        centred.wrapping_mul(gain)
    } else {
        let product = centred as i64 * gain as i64;
        ((product + (1 << (shift - 1))) >> shift) as i32
    }
}

/// Parameters of the attention softmax.
#[derive(Clone, Copy, Debug)]
pub struct Softmax<'a> {
    /// Channels of K (and of Q).
    pub channels: usize,
    /// Positions the softmax runs over.
    pub positions: usize,
    /// Zero point of K.
    pub key_zero_point: i32,
    /// Zero point of Q.
    pub query_zero_point: i32,
    /// `scale_K · scale_Q · 2^logit_shift / step` as `(multiplier, shift)` ([`logit_shift`]).
    pub index_requant: (i32, i32),
    /// Little-endian `u32` entries `round(2^16 · exp(-i · step))`.
    pub table: &'a [u8],
    /// The width of K and Q (inputs outside it count as its nearest end).
    pub activations: ActivationBits,
}

impl Softmax<'_> {
    fn check(&self, key: &[i16], query: &[i16], logits: &[i32], weights: &[u16]) -> Result<(), Error> {
        let n = self.channels * self.positions;
        let entries = self.table.len() / 4;
        let ok = key.len() == n
            && query.len() == n
            && logits.len() == self.positions
            && weights.len() == self.positions
            && self.positions > 0
            && self.positions <= 1 << 15
            && self.channels <= MAX_CHANNELS
            && self.key_zero_point.unsigned_abs() <= self.activations.magnitude()
            && self.query_zero_point.unsigned_abs() <= self.activations.magnitude()
            && self.table.len().is_multiple_of(4)
            && (1..=MAX_TABLE_LEN).contains(&entries)
            && le_u32(self.table, 0) == TABLE_ONE
            && (0..entries).all(|i| le_u32(self.table, i) <= TABLE_ONE);
        if ok {
            Ok(())
        } else {
            Err(Error::Shape)
        }
    }
}

/// Attention weights `W` (Q15, summing to about 2^15) from K and Q.
///
/// `logits` is scratch of `positions` entries; `weights` receives `W`.
pub fn softmax(
    p: &Softmax<'_>,
    key: &[i16],
    query: &[i16],
    logits: &mut [i32],
    weights: &mut [u16],
) -> Result<(), Error> {
    p.check(key, query, logits, weights)?;
    logits.fill(0);
    let channels = p.channels.max(1); // `check` holds; `.max(1)` lets the compiler see no panic
    let pixels = key.chunks_exact(channels).zip(query.chunks_exact(channels));
    let value = |v: i16| p.activations.clamp(v as i32);
    let index_requant = Requantizer::new(p.index_requant.0, p.index_requant.1);
    let last = (p.table.len() / 4).saturating_sub(1) as i32;
    let shift = logit_shift(p.activations);
    for (l, (k, q)) in logits.iter_mut().zip(pixels) {
        *l = if shift == 0 {
            // Inside the bound `check` holds (`MAX_CHANNELS`): no term, sum or gap wraps.
            k.iter().zip(q).fold(0i32, |sum, (&k, &q)| {
                sum.wrapping_add((value(k) - p.key_zero_point).wrapping_mul(value(q) - p.query_zero_point))
            })
        } else {
            // At most 15 terms below `2^32` each: no `i64` sum wraps, and
            // shifted it is within `15 · 2^26`, like a 13-bit logit.
            let sum = k.iter().zip(q).fold(0i64, |sum, (&k, &q)| {
                sum + (value(k) - p.key_zero_point) as i64 * (value(q) - p.query_zero_point) as i64
            });
            ((sum + (1 << (shift - 1))) >> shift) as i32
        };
    }
    let max = logits.iter().copied().max().unwrap_or(0);
    let mut sum: u32 = 0;
    for l in logits.iter_mut() {
        let index = index_requant.apply(max - *l).clamp(0, last);
        let e = le_u32(p.table, index as usize);
        sum += e;
        // Keep e_p in place of the logit until the sum is known.
        *l = e as i32;
    }
    // sum >= e at the maximum = 2^16 > 0.
    let sum = sum.max(1);
    for (w, &e) in weights.iter_mut().zip(logits.iter()) {
        let scaled = ((e as u32) << WEIGHT_BITS) + sum / 2;
        *w = (scaled / sum) as u16;
    }
    Ok(())
}

/// Reference softmax in `f64` from the real logit scale: what [`softmax`] approximates.
#[cfg(feature = "std")]
pub fn softmax_reference_f64(p: &Softmax<'_>, logit_scale: f64, key: &[i16], query: &[i16]) -> std::vec::Vec<f64> {
    let logits: std::vec::Vec<f64> = (0..p.positions)
        .map(|pos| {
            (0..p.channels)
                .map(|c| {
                    let k = key[pos * p.channels + c] as f64 - p.key_zero_point as f64;
                    let q = query[pos * p.channels + c] as f64 - p.query_zero_point as f64;
                    k * q * logit_scale
                })
                .sum()
        })
        .collect();
    let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let exps: std::vec::Vec<f64> = logits.iter().map(|l| (l - max).exp()).collect();
    let sum: f64 = exps.iter().sum();
    exps.into_iter().map(|e| e / sum).collect()
}

/// The exponential table for a `step` in nats and `entries` entries (host side).
#[cfg(feature = "std")]
pub fn exp_table(step: f64, entries: usize) -> std::vec::Vec<u32> {
    (0..entries)
        .map(|i| (TABLE_ONE as f64 * (-(i as f64) * step).exp()).round() as u32)
        .collect()
}

/// Parameters of the gate `F' = W ⊙ F + F`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Gate {
    /// Zero point of F.
    pub zero_point: i32,
    /// Zero point of F'.
    pub out_zero_point: i32,
    /// `scale_F / (2^(15 − gate_shift) · scale_out)` as `(multiplier, shift)` ([`gate_shift`]).
    pub requant: (i32, i32),
    /// The width of F and F' (inputs outside it count as its nearest end).
    pub activations: ActivationBits,
}

/// `(F − z) · (2^15 + W)` is at most `8192 · (2^15 + 2^16)` in magnitude
/// for inputs of 13 bits and `|z| <= 4096`: always inside `i32`; wider,
/// shifted right by [`gate_shift`], below `2^30`.
fn check_gate(p: &Gate, features: &[i16], weights: &[u16], out: &[i16]) -> Result<(), Error> {
    if !weights.is_empty()
        && features.len().is_multiple_of(weights.len())
        && out.len() == features.len()
        && p.zero_point.unsigned_abs() <= p.activations.magnitude()
    {
        Ok(())
    } else {
        Err(Error::Shape)
    }
}

/// Fast path: one pass over the pixels, `W` read once per pixel
/// (channels-last), compiled for the host's vector extension
/// ([`mac::with_vector_extensions`]: the channels of a pixel vectorize with AVX2).
pub fn gate(p: &Gate, features: &[i16], weights: &[u16], out: &mut [i16]) -> Result<(), Error> {
    check_gate(p, features, weights, out)?;
    run_gate(p, features, weights, out);
    Ok(())
}

/// [`gate_pixels`] once for every caller.
#[inline(never)]
fn run_gate(p: &Gate, features: &[i16], weights: &[u16], out: &mut [i16]) {
    mac::with_vector_extensions(GateKernel {
        p,
        features,
        weights,
        out,
    });
}

/// [`gate_pixels`] as a [`mac::Kernel`].
struct GateKernel<'p, 'f, 'o> {
    p: &'p Gate,
    features: &'f [i16],
    weights: &'f [u16],
    out: &'o mut [i16],
}

impl mac::Kernel for GateKernel<'_, '_, '_> {
    type Output = ();
    #[inline(always)]
    fn run<M: mac::Mac>(self) {
        let requant = Requantizer::new(self.p.requant.0, self.p.requant.1);
        let (p, f, w, o) = (self.p, self.features, self.weights, self.out);
        // The shift a compile-time constant: a 64-bit shift by a variable
        // amount is a branchy sequence on the Cortex-M7.
        match (requant.shifts_left(), gate_shift(p.activations)) {
            (true, 0) => gate_pixels::<false, 0>(p, &requant, f, w, o),
            (false, 0) => gate_pixels::<true, 0>(p, &requant, f, w, o),
            (true, 1) => gate_pixels::<false, 1>(p, &requant, f, w, o),
            (false, 1) => gate_pixels::<true, 1>(p, &requant, f, w, o),
            (true, 2) => gate_pixels::<false, 2>(p, &requant, f, w, o),
            (false, 2) => gate_pixels::<true, 2>(p, &requant, f, w, o),
            (true, _) => gate_pixels::<false, 3>(p, &requant, f, w, o),
            (false, _) => gate_pixels::<true, 3>(p, &requant, f, w, o),
        }
    }
}

/// The gate on checked inputs. `RIGHT`: the requantization shifts right
/// only, so [`Requantizer::apply_without_left_shift`] gives what
/// [`Requantizer::apply`] does (`(F − z) · (2^15 + W)` is never `i32::MIN`,
/// see [`check_gate`]). `SHIFT`: [`gate_shift`] of the activations (at
/// most 3), decided once a call.
#[inline(always)]
fn gate_pixels<const RIGHT: bool, const SHIFT: u32>(
    p: &Gate,
    requant: &Requantizer,
    features: &[i16],
    weights: &[u16],
    out: &mut [i16],
) {
    let channels = (features.len() / weights.len().max(1)).max(1);
    let (min, max) = (p.activations.min(), p.activations.max());
    let pixels = features.chunks_exact(channels).zip(out.chunks_exact_mut(channels));
    for ((f_pixel, o_pixel), &w) in pixels.zip(weights) {
        for (o, &f) in o_pixel.iter_mut().zip(f_pixel) {
            let v = gated(p.activations.clamp(f as i32) - p.zero_point, w, SHIFT);
            *o = if RIGHT {
                requant
                    .apply_without_left_shift(v)
                    .saturating_add(p.out_zero_point)
                    .max(min)
                    .min(max) as i16
            } else {
                requant.to_activation(v, p.out_zero_point, min, max)
            };
        }
    }
}

/// Reference: by index, with the exact requantization.
pub fn gate_reference(p: &Gate, features: &[i16], weights: &[u16], out: &mut [i16]) -> Result<(), Error> {
    check_gate(p, features, weights, out)?;
    let channels = features.len() / weights.len();
    let (min, max) = (p.activations.min() as i64, p.activations.max() as i64);
    let s = gate_shift(p.activations);
    for i in 0..features.len() {
        let f = (features[i] as i64).clamp(min, max);
        let product = (f - p.zero_point as i64) * ((1i64 << WEIGHT_BITS) + weights[i / channels] as i64);
        // Rounded half up by `gate_shift` (0 up to 13 bits): `floor((v + 2^s / 2) / 2^s)`.
        let v = match s {
            0 => product,
            _ => (product + (1 << (s - 1))).div_euclid(1 << s),
        };
        let r = crate::quant::reference::multiply_by_quantized_multiplier(v as i32, p.requant.0, p.requant.1) as i64;
        out[i] = (r + p.out_zero_point as i64).clamp(min, max) as i16;
    }
    Ok(())
}
