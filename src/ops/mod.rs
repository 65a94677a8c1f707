//! Quantized operators with TFLite's conventions, over activations of 8 to
//! 16 bits ([`ActivationBits`]).
//!
//! Each op has a fast path (what inference runs) and, beside it, a plain
//! reference written for obviousness: straight loops over every index, wide
//! integers, explicit bounds checks. Tests draw random shapes and values and
//! require the two to agree bit for bit (the softmax: within the bound its
//! module documents, against an `f64` reference).
//!
//! Activations are channels-last (`[H][W][C]`, H = W = `size`), as in
//! TFLite and CMSIS-NN: a pixel's channels are contiguous, so the
//! convolution copies them with word loads and a two-input concatenation is
//! read part by part at each pixel. Every activation is an `i16` holding a
//! value of [`ActivationBits`] bits (TFLite's int8 when 8; 12 for the
//! shipped model, whose int8 grid cost a code of the map on a quarter of the
//! cells): the int16 operand the multiply-accumulate instructions take
//! anyway, so the wider grid costs memory, not multiplies. Only the raster, which the caller owns, is
//! channels-first ([`Layout`]). Per-channel
//! parameters arrive as the little-endian bytes of the blob and are read in
//! place, never copied: `bias` is one `i32` per output channel, `requant` a
//! `(multiplier, shift)` pair of `i32`s per output channel.
//!
//! Every op checks its shapes first and returns [`Error::Shape`](crate::error::Error::Shape)
//! rather than indexing out of bounds.

pub mod add;
pub mod attention;
pub mod cdf_head;
pub mod conv;
pub mod floor;
pub mod head;
pub mod mac;
pub mod pool;
pub mod upsample;

/// The order of a tensor's elements.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Layout {
    /// `[H][W][C]`: every activation of the network.
    ChannelsLast,
    /// `[C][H][W]`: the raster (one plane per input channel).
    ChannelsFirst,
}

/// The `index`-th little-endian `i32` of `bytes` (0 past the end; callers check lengths first).
pub(crate) fn le_i32(bytes: &[u8], index: usize) -> i32 {
    match bytes.get(index * 4..index * 4 + 4) {
        Some(&[a, b, c, d]) => i32::from_le_bytes([a, b, c, d]),
        _ => 0,
    }
}

/// The `index`-th little-endian `u32` of `bytes` (0 past the end).
pub(crate) fn le_u32(bytes: &[u8], index: usize) -> u32 {
    le_i32(bytes, index) as u32
}

pub use crate::quant::ActivationBits;
