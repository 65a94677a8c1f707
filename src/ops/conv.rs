//! 2-D convolution, stride 1, "same" padding with the input zero point,
//! optional dilation and ReLU, per-output-channel requantization.
//!
//! Two input tensors are read as their concatenation along channels, which
//! is how the decoder's skip connections are joined without a copy: both must
//! share one scale and zero point (the quantizer sees to it), exactly as
//! TFLite Micro requires of an int8 concatenation.

use super::{activation_min, le_i32};
use crate::geometry::GRID;
use crate::quant::{reference as exact, requantize_to_i8};
use crate::Error;

/// A convolution's shape and parameters. Weights are `[out][in][k][k]` int8 bytes.
#[derive(Clone, Copy, Debug)]
pub struct Conv<'a> {
    /// Input channels (all inputs together).
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Side of input and output in cells (at most [`GRID`]).
    pub size: usize,
    /// Kernel side (odd).
    pub kernel: usize,
    /// Spacing of the kernel taps.
    pub dilation: usize,
    /// Zero point of the input(s): also the padding value.
    pub input_zero_point: i32,
    /// Zero point of the output.
    pub output_zero_point: i32,
    /// Clamp the output at the zero point (ReLU).
    pub relu: bool,
    /// `out · in · k · k` int8 weights.
    pub weights: &'a [u8],
    /// `out` little-endian `i32` biases at scale `in_scale · w_scale`.
    pub bias: &'a [u8],
    /// `out` little-endian `(multiplier, shift)` `i32` pairs.
    pub requant: &'a [u8],
}

impl Conv<'_> {
    fn check(&self, inputs: &[&[i8]], out: &[i8]) -> Result<(), Error> {
        let cells = self.size * self.size;
        let k2 = self.kernel * self.kernel;
        let input_len: usize = inputs.iter().map(|part| part.len()).sum();
        let ok = self.size > 0
            && self.size <= GRID
            && self.kernel % 2 == 1
            && self.dilation > 0
            && inputs.iter().all(|part| part.len().checked_rem(cells) == Some(0))
            && input_len == self.in_channels * cells
            && out.len() == self.out_channels * cells
            && self.weights.len() == self.out_channels * self.in_channels * k2
            && self.bias.len() == 4 * self.out_channels
            && self.requant.len() == 8 * self.out_channels;
        if ok {
            Ok(())
        } else {
            Err(Error::Shape)
        }
    }
}

/// Fast path: for each output row, accumulate one kernel tap at a time over
/// the whole row (a contiguous slice of the input row), so the inner loop has
/// no bounds tests and padding taps are skipped, not multiplied by zero.
pub fn conv2d(p: &Conv<'_>, inputs: &[&[i8]], out: &mut [i8]) -> Result<(), Error> {
    p.check(inputs, out)?;
    // Sizes carry `.max(1)` and slices come from `get`: `check` has made them
    // valid already; this only lets the compiler prove that nothing here can
    // panic (the firmware links with a panic handler that must stay unreachable).
    let (n, k, d) = (p.size.max(1), p.kernel.max(1), p.dilation);
    let (cells, k2) = (n * n, (k * k).max(1));
    let per_output = (p.in_channels * k2).max(1);
    let pad = (k / 2 * d) as isize;
    let zp = p.input_zero_point;
    let act_min = activation_min(p.relu, p.output_zero_point);
    let mut row_acc = [0i32; GRID];
    let acc = row_acc.get_mut(..n).ok_or(Error::Shape)?;

    for (co, (out_plane, w_co)) in out
        .chunks_exact_mut(cells)
        .zip(p.weights.chunks_exact(per_output))
        .enumerate()
    {
        let bias = le_i32(p.bias, co);
        let (multiplier, shift) = (le_i32(p.requant, 2 * co), le_i32(p.requant, 2 * co + 1));
        for (y, out_row) in out_plane.chunks_exact_mut(n).enumerate() {
            acc.fill(bias);
            let planes = inputs.iter().flat_map(|part| part.chunks_exact(cells));
            for (plane, w_ci) in planes.zip(w_co.chunks_exact(k2)) {
                for (ky, w_row) in w_ci.chunks_exact(k).enumerate() {
                    let iy = y as isize + (ky * d) as isize - pad;
                    if iy < 0 || iy >= n as isize {
                        continue;
                    }
                    let Some(in_row) = plane.get(iy as usize * n..(iy as usize + 1) * n) else {
                        continue;
                    };
                    for (kx, &w) in w_row.iter().enumerate() {
                        let dx = (kx * d) as isize - pad;
                        let x0 = (-dx).max(0) as usize;
                        let x1 = (n as isize - dx).min(n as isize).max(0) as usize;
                        let src = in_row.get((x0 as isize + dx) as usize..(x1 as isize + dx).max(0) as usize);
                        let (Some(dst), Some(src)) = (acc.get_mut(x0..x1), src) else {
                            continue;
                        };
                        let w = w as i8 as i32;
                        for (a, &v) in dst.iter_mut().zip(src) {
                            *a += w * (v as i32 - zp);
                        }
                    }
                }
            }
            for (o, &a) in out_row.iter_mut().zip(acc.iter()) {
                *o = requantize_to_i8(a, multiplier, shift, p.output_zero_point, act_min, 127);
            }
        }
    }
    Ok(())
}

/// Reference: every output, every tap, padding read as the zero point,
/// `i64` accumulation, requantization from its exact definition.
pub fn conv2d_reference(p: &Conv<'_>, inputs: &[&[i8]], out: &mut [i8]) -> Result<(), Error> {
    p.check(inputs, out)?;
    let (n, k, d) = (p.size as i64, p.kernel as i64, p.dilation as i64);
    let cells = (n * n) as usize;
    let value = |c: usize, y: i64, x: i64| -> i64 {
        if y < 0 || y >= n || x < 0 || x >= n {
            return p.input_zero_point as i64;
        }
        let mut c = c;
        for part in inputs {
            let channels = part.len() / cells;
            if c < channels {
                return part[c * cells + (y * n + x) as usize] as i64;
            }
            c -= channels;
        }
        unreachable!("channel past the inputs")
    };
    for co in 0..p.out_channels {
        for y in 0..n {
            for x in 0..n {
                let mut acc = le_i32(p.bias, co) as i64;
                for ci in 0..p.in_channels {
                    for ky in 0..k {
                        for kx in 0..k {
                            let w_index = ((co * p.in_channels + ci) as i64 * k + ky) * k + kx;
                            let w = p.weights[w_index as usize] as i8 as i64;
                            let v = value(ci, y + (ky - k / 2) * d, x + (kx - k / 2) * d);
                            acc += w * (v - p.input_zero_point as i64);
                        }
                    }
                }
                let acc = acc.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
                let scaled = exact::multiply_by_quantized_multiplier(
                    acc,
                    le_i32(p.requant, 2 * co),
                    le_i32(p.requant, 2 * co + 1),
                );
                let q = (scaled as i64 + p.output_zero_point as i64)
                    .clamp(activation_min(p.relu, p.output_zero_point) as i64, 127);
                out[co * cells + (y * n + x) as usize] = q as i8;
            }
        }
    }
    Ok(())
}
