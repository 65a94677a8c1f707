//! Multiply-accumulate kernels for the convolution: the one module of the
//! crate allowed `unsafe`, for the Cortex-M DSP instructions and the x86-64
//! vector intrinsics.
//!
//! The convolution ([`super::conv`]) copies the `i16` activations of two output
//! pixels into [`Columns`] (the raw values: the convolution folds
//! the input zero point into its bias, so padding is the zero point), then
//! asks for tiles of dot products against the `i16` weights: 2 output
//! channels × 2 pixels ([`dot_2x2`]), or 4 × 2 requantized ([`Mac::tile_4x2`])
//! where the vector width pays. Where the columns' elements sit is this
//! module's business (`Columns::slot`), chosen per target so that the inner
//! loop does no shuffling:
//!
//! - **Cortex-M with DSP** (`thumbv7em`): per group of four reduction
//!   indices `k0..k3`, the words `(x_k0, x_k1)`, `(x_k2, x_k3)` of pixel 0,
//!   then the same of pixel 1. The weights are stored as `i16` (see
//!   [`crate::blob::VERSION`]), so a word of weights is the other operand of
//!   one `SMLAD` as it is: 13 instructions for 16 MACs with `LDRD` weight
//!   loads (weights 4-byte aligned in memory), 15 with `LDR`s otherwise,
//!   plus a quarter of a loop branch (CMSIS-NN's `arm_nn_mat_mult_kernel_s8_s16`,
//!   which unpacks int8 weights with `SXTB16`, does 20). Stable Rust has no
//!   `__smlad`, and LLVM does not form `SMLAD` from safe code here, hence
//!   `asm!`.
//! - **Everywhere else**: each pixel's column in reduction order, so that the
//!   safe loop of [`dot_2x2`] vectorizes; with the `std` feature on x86-64,
//!   [`with_vector_extensions`] runs the convolution and the addition
//!   compiled for AVX2 (and AVX-VNNI) when the CPU has them.
//!
//! All compute the same integer sums in wrapping `i32` arithmetic, so the
//! result is the same on every target; [`dot_2x2_portable`] is the safe path
//! and is compiled everywhere, and the tests (on the host, and in the
//! firmware under QEMU) hold every other path to it bit for bit.
#![allow(unsafe_code)]

use crate::arch::{LayerKind, LAYERS, LAYER_COUNT};
use crate::quant::Requantizer;

/// The longest reduction of any convolution of the spec (`in_channels · k²`).
pub const MAX_DEPTH: usize = {
    let mut max = 0;
    let mut i = 0;
    while i < LAYER_COUNT {
        let l = &LAYERS[i];
        if matches!(l.kind, LayerKind::Conv) && l.weight_count() / l.out_channels > max {
            max = l.weight_count() / l.out_channels;
        }
        i += 1;
    }
    max
};

/// Reduction indices per group of the DSP layout.
const GROUP: usize = 4;
/// Room for two pixels' columns, rounded up to whole groups.
const HALVES: usize = 2 * MAX_DEPTH.div_ceil(GROUP) * GROUP;

/// The int16 columns of two output pixels (one value for every tap and
/// input channel: the convolution writes raw inputs and pads with the zero
/// point), in the layout of this target.
#[derive(Clone)]
#[repr(C, align(8))]
pub struct Columns {
    halves: [i16; HALVES],
}

/// Where [`Columns::put_window`] reads and writes (see there). Offsets,
/// strides and lengths in the source count activations (`i16`s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Window {
    /// Offset of pixel 0's first value.
    pub start: usize,
    /// Values between kernel rows.
    pub row_stride: usize,
    /// Kernel rows.
    pub rows: usize,
    /// Values between the runs of one row.
    pub tap_stride: usize,
    /// Runs per row.
    pub taps: usize,
    /// Values per run.
    pub run: usize,
    /// Reduction indices between runs.
    pub k_stride: usize,
    /// Reduction index of the first run.
    pub k_offset: usize,
    /// Values from pixel 0's data to pixel 1's.
    pub pixel_step: usize,
}

impl Default for Columns {
    fn default() -> Self {
        Self::new()
    }
}

/// The DSP layout is used: a `thumbv7em` target (Cortex-M4/M7), see `build.rs`.
const DSP: bool = cfg!(eomap_dsp);

impl Columns {
    /// Bytes of a [`Columns`] (kept on the stack of [`super::conv::conv2d`]).
    pub const BYTES: usize = core::mem::size_of::<Self>();

    /// Zeroed columns.
    pub const fn new() -> Self {
        Self { halves: [0; HALVES] }
    }

    /// Index of reduction index `k` of `pixel` (0 or 1).
    #[inline(always)]
    const fn slot(pixel: usize, k: usize) -> usize {
        if DSP {
            // Group g of pixel p: halves 8g + 4p + [k0, k1, k2, k3].
            2 * GROUP * (k / GROUP) + GROUP * pixel + k % GROUP
        } else {
            pixel * (HALVES / 2) + k
        }
    }

    /// Sets reduction index `k` of `pixel` to `value` (ignored past the end).
    #[inline(always)]
    pub fn put(&mut self, pixel: usize, k: usize, value: i16) {
        if let Some(h) = self.halves.get_mut(Self::slot(pixel, k)) {
            *h = value;
        }
    }

    /// Sets reduction indices `k..k + 4` of `pixel` to `four`.
    #[inline(always)]
    pub fn put4(&mut self, pixel: usize, k: usize, four: [i16; 4]) {
        if DSP && k.is_multiple_of(GROUP) {
            // One group: its four halves are contiguous.
            let start = Self::slot(pixel, k);
            if let Some(dst) = self.halves.get_mut(start..start + GROUP) {
                dst.copy_from_slice(&four);
            }
        } else {
            for (i, &v) in four.iter().enumerate() {
                self.put(pixel, k + i, v);
            }
        }
    }

    /// Sets `src.len()` consecutive reduction indices from `k` of `pixel` to `src`.
    #[inline(always)]
    pub fn put_run(&mut self, pixel: usize, k: usize, src: &[i16]) {
        if DSP && k.is_multiple_of(GROUP) {
            let whole = src.len() - src.len() % GROUP;
            let start = Self::slot(pixel, k);
            // Whole groups are 8 halves apart; the last needs only its own 4.
            let end = (start + 2 * whole).saturating_sub(GROUP);
            if let (Some(dst), Some(body)) = (self.halves.get_mut(start..end), src.get(..whole)) {
                copy_run(dst, body);
            }
            for (i, &v) in src.iter().enumerate().skip(whole) {
                self.put(pixel, k + i, v);
            }
        } else if DSP {
            for (i, &v) in src.iter().enumerate() {
                self.put(pixel, k + i, v);
            }
        } else {
            let start = Self::slot(pixel, k);
            if let Some(dst) = self.halves.get_mut(start..start + src.len()) {
                dst.copy_from_slice(src);
            }
        }
    }

    /// Fills both pixels from one channels-last input whose taps are all
    /// inside (no padding): for every row `r < rows` and tap `t < taps`, the
    /// `run` values at `src[start + r·row_stride + t·tap_stride..]` (pixel 0)
    /// and `pixel_step` bytes further on (pixel 1) become reduction indices
    /// `(r·taps + t)·k_stride + k_offset..`. Returns false, writing nothing,
    /// if any of it is out of bounds.
    #[inline(always)]
    pub fn put_window(&mut self, src: &[i16], w: &Window) -> bool {
        let last_src =
            w.start + (w.rows.max(1) - 1) * w.row_stride + (w.taps.max(1) - 1) * w.tap_stride + w.pixel_step + w.run;
        let last_k = ((w.rows * w.taps).max(1) - 1) * w.k_stride + w.k_offset + w.run;
        if w.rows == 0 || w.taps == 0 || last_src > src.len() || last_k > HALVES / 2 {
            return false;
        }
        #[cfg(eomap_dsp)]
        if w.k_stride.is_multiple_of(GROUP) && w.k_offset.is_multiple_of(GROUP) && w.run.is_multiple_of(GROUP) {
            // Checked above: every read inside `src`, every index below `HALVES / 2`.
            dsp::copy_window(&mut self.halves, src, w);
            return true;
        }
        for r in 0..w.rows {
            for t in 0..w.taps {
                let at = w.start + r * w.row_stride + t * w.tap_stride;
                let k = (r * w.taps + t) * w.k_stride + w.k_offset;
                let (Some(a), Some(b)) = (
                    src.get(at..at + w.run),
                    src.get(at + w.pixel_step..at + w.pixel_step + w.run),
                ) else {
                    continue;
                };
                self.put_run(0, k, a);
                self.put_run(1, k, b);
            }
        }
        true
    }

    /// Sets `len` consecutive reduction indices from `k` of `pixel` to 0.
    #[inline(always)]
    pub fn put_zeros(&mut self, pixel: usize, k: usize, len: usize) {
        self.put_fill(pixel, k, len, 0);
    }

    /// Sets `len` consecutive reduction indices from `k` of `pixel` to
    /// `value` (the padding: the input zero point, as the columns are raw).
    #[inline(always)]
    pub fn put_fill(&mut self, pixel: usize, k: usize, len: usize, value: i16) {
        if DSP && k.is_multiple_of(GROUP) && len.is_multiple_of(GROUP) {
            for g in 0..len / GROUP {
                let start = Self::slot(pixel, k + GROUP * g);
                if let Some(dst) = self.halves.get_mut(start..start + GROUP) {
                    dst.fill(value);
                }
            }
        } else if !DSP {
            let start = Self::slot(pixel, k);
            if let Some(dst) = self.halves.get_mut(start..start + len) {
                dst.fill(value);
            }
        } else {
            for i in 0..len {
                self.put(pixel, k + i, value);
            }
        }
    }

    /// Reduction index `k` of `pixel` (0 past the end).
    #[inline(always)]
    fn get(&self, pixel: usize, k: usize) -> i32 {
        self.halves.get(Self::slot(pixel, k)).map_or(0, |&h| h as i32)
    }
}

/// The DSP layout's runs: every four values of `src` (whole groups) become
/// the group `(x0, x1, x2, x3)` at the start of each 8 halves of `dst`
/// (the other 4 belong to the other pixel and are left alone; the last group
/// needs only its own 4 halves).
#[cfg_attr(not(eomap_dsp), allow(dead_code))]
#[inline(always)]
fn copy_run(dst: &mut [i16], src: &[i16]) {
    #[cfg(eomap_dsp)]
    {
        dsp::copy_run(dst, src)
    }
    #[cfg(not(eomap_dsp))]
    {
        copy_run_portable(dst, src)
    }
}

/// The safe [`copy_run`].
#[cfg_attr(eomap_dsp, allow(dead_code))]
fn copy_run_portable(dst: &mut [i16], src: &[i16]) {
    for (group, four) in dst.chunks_mut(2 * GROUP).zip(src.chunks_exact(GROUP)) {
        for (h, &v) in group.iter_mut().zip(four) {
            *h = v;
        }
    }
}

/// Self-check of the column writers on this target (used by the tests and
/// run by the firmware under QEMU, where the DSP layout is live): for every
/// start `k` and length up to [`MAX_DEPTH`], [`Columns::put_run`] and
/// [`Columns::put_zeros`] leave exactly what single [`Columns::put`]s do, for
/// both pixels, without touching anything else, and three
/// [`Columns::put_window`] shapes do too. Returns the number of cases
/// checked (`MAX_DEPTH + 4`), or 0 at the first difference.
pub fn check_columns() -> usize {
    let src: [i16; MAX_DEPTH] = core::array::from_fn(|i| (i as i32 * 37 - 2048) as i16);
    let mut checked = 0;
    for k in 0..=MAX_DEPTH {
        let len = MAX_DEPTH - k;
        let (mut run, mut single) = (Columns::new(), Columns::new());
        run.halves.fill(99);
        single.halves.fill(99);
        let pixel = k % 2;
        run.put_run(pixel, k, &src[..len]);
        for (i, &v) in src[..len].iter().enumerate() {
            single.put(pixel, k + i, v);
        }
        let zeros = len.min(13);
        run.put_zeros(1 - pixel, k, zeros);
        for i in 0..zeros {
            single.put(1 - pixel, k + i, 0);
        }
        if run.halves != single.halves {
            return 0;
        }
        checked += 1;
    }
    // Windows: a 3x3 kernel over 4-channel pixels of an 8-wide image, one
    // copy of the whole row (taps 1) and one run per tap (taps 3, the
    // second input of a concatenation at k_offset 4), against single puts.
    let image: [i16; 8 * 8 * 8] = core::array::from_fn(|i| (i as i32 * 53 - 2000) as i16);
    for (taps, run, k_stride, k_offset, channels) in [(1, 24, 24, 0, 8), (3, 4, 12, 4, 8), (3, 8, 8, 0, 8)] {
        let w = Window {
            start: 8 * channels + channels,
            row_stride: 8 * channels,
            rows: 3,
            tap_stride: channels,
            taps,
            run,
            k_stride,
            k_offset,
            pixel_step: channels,
        };
        let (mut window, mut single) = (Columns::new(), Columns::new());
        if !window.put_window(&image, &w) {
            return 0;
        }
        for r in 0..w.rows {
            for t in 0..w.taps {
                let at = w.start + r * w.row_stride + t * w.tap_stride;
                let k = (r * w.taps + t) * w.k_stride + w.k_offset;
                for i in 0..w.run {
                    let value = |at: usize| image.get(at).copied().unwrap_or(0);
                    single.put(0, k + i, value(at + i));
                    single.put(1, k + i, value(at + w.pixel_step + i));
                }
            }
        }
        if window.halves != single.halves {
            return 0;
        }
        checked += 1;
    }
    checked
}

/// `[w0·x0, w0·x1, w1·x0, w1·x1]` over the first `depth` reduction indices:
/// two output channels' int8 weights `w0`, `w1` against the columns of
/// pixels 0 and 1, in wrapping `i32` arithmetic. Weights past `depth` are
/// ignored; missing ones count as 0.
#[inline(always)]
pub fn dot_2x2(columns: &Columns, depth: usize, w0: &[u8], w1: &[u8]) -> [i32; 4] {
    #[cfg(eomap_dsp)]
    {
        dsp::dot_2x2(columns, depth, w0, w1)
    }
    #[cfg(not(eomap_dsp))]
    {
        dot_2x2_vectorizable(columns, depth, w0, w1)
    }
}

/// The multiply-accumulate a [`Kernel`] is handed: [`dot_2x2`] (the target's
/// own) or, on x86-64 hosts with AVX2, the same sums with AVX2 intrinsics.
/// Sealed: only [`with_vector_extensions`] picks one.
pub trait Mac: sealed::Sealed {
    /// Whether [`Mac::tile_4x2`] is faster than two [`Mac::dot_2x2`] tiles
    /// (it is with AVX2, whose requantization runs eight lanes at a time; on
    /// the Cortex-M7 the pairs measured 2.5 % fewer instructions).
    const QUADS: bool = false;

    /// As [`dot_2x2`].
    fn dot_2x2(columns: &Columns, depth: usize, w0: &[u8], w1: &[u8]) -> [i32; 4];

    /// The int8 addition from its two inputs' tables, element by element
    /// ([`Tabulated::one`]); AVX2 does eight at a time.
    #[inline(always)]
    fn add_tabulated(t: &Tabulated, a: &[i16], b: &[i16], out: &mut [i16]) {
        for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
            *o = t.one(x, y);
        }
    }

    /// Four output channels × the two pixels, requantized: `[pixel][channel]`.
    /// By default two [`dot_2x2`] tiles and [`Quad::requantize`].
    #[inline(always)]
    fn tile_4x2(columns: &Columns, depth: usize, w: [&[u8]; 4], q: &Quad) -> [[i16; 4]; 2] {
        let [a00, a01, a10, a11] = Self::dot_2x2(columns, depth, w[0], w[1]);
        let [b00, b01, b10, b11] = Self::dot_2x2(columns, depth, w[2], w[3]);
        q.requantize([[a00, a10, b00, b10], [a01, a11, b01, b11]])
    }
}

/// An int8 addition with each input's rescaling tabulated over its 256
/// values (see [`super::add`]): `out = sum(a[x] + b[y])`.
#[derive(Clone, Debug)]
pub struct Tabulated {
    /// `a[x + 128]`: the first input's value `x` rescaled.
    pub a: [i32; 256],
    /// `b[y + 128]`: the second input's value `y` rescaled.
    pub b: [i32; 256],
    /// The sum's requantization.
    pub sum: Requantizer,
    /// Zero point of the output.
    pub zero_point: i32,
    /// Whether every table entry is within ±2^28 (so the sum of two cannot
    /// saturate), the sum's shift is a right shift, its multiplier
    /// non-negative and the zero point an int8: what the vector path needs.
    vectorizable: bool,
}

impl Tabulated {
    /// The tables and the sum's requantization.
    pub fn new(a: [i32; 256], b: [i32; 256], sum: Requantizer, zero_point: i32) -> Self {
        let (m, left, _, _) = sum.parts();
        let small = |t: &[i32; 256]| t.iter().all(|v| v.unsigned_abs() < 1 << 28);
        let vectorizable = small(&a) && small(&b) && m >= 0 && left == 0 && (-128..=127).contains(&zero_point);
        Self {
            a,
            b,
            sum,
            zero_point,
            vectorizable,
        }
    }

    /// One element: both tables, the saturating sum, its requantization.
    /// Inputs outside int8 count as its nearest end (as [`super::add::add`] says).
    #[inline(always)]
    pub fn one(&self, x: i16, y: i16) -> i16 {
        let index = |v: i16| (v.clamp(-128, 127) + 128) as u8 as usize;
        let (sa, sb) = (self.a[index(x)], self.b[index(y)]);
        self.sum
            .to_activation(sa.saturating_add(sb), self.zero_point, -128, 127)
    }

    /// See the field of that name.
    pub fn vectorizable(&self) -> bool {
        self.vectorizable
    }
}

/// Four output channels' bias and requantization, with the output's zero
/// point and clamp: what [`Mac::tile_4x2`] needs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Quad {
    /// Biases.
    pub bias: [i32; 4],
    /// Requantizers.
    pub requantizers: [Requantizer; 4],
    /// Zero point of the output.
    pub zero_point: i32,
    /// Lower clamp (the zero point after a ReLU, else the activations' lowest value).
    pub min: i32,
    /// Upper clamp (the activations' highest value).
    pub max: i32,
    /// The requantizers' multipliers, right shifts and remainder masks, lane by lane.
    lanes: [[i32; 4]; 3],
    /// See [`Quad::vectorizable`].
    vectorizable: bool,
}

impl Quad {
    /// The quad of four channels' biases and requantizers.
    pub fn new(bias: [i32; 4], requantizers: [Requantizer; 4], zero_point: i32, [min, max]: [i32; 2]) -> Self {
        let parts = requantizers.map(|r| r.parts());
        let in_i16 = |v: i32| (-(1 << 15)..1 << 15).contains(&v);
        let vectorizable = parts.iter().all(|&(m, left, _, _)| m >= 0 && left == 0)
            && in_i16(zero_point)
            && in_i16(min)
            && in_i16(max);
        Self {
            bias,
            requantizers,
            zero_point,
            min,
            max,
            lanes: [parts.map(|p| p.0), parts.map(|p| p.2 as i32), parts.map(|p| p.3)],
            vectorizable,
        }
    }

    /// `sums[pixel][channel]` plus bias, requantized: the scalar definition.
    #[inline(always)]
    pub fn requantize(&self, sums: [[i32; 4]; 2]) -> [[i16; 4]; 2] {
        sums.map(|pixel| {
            core::array::from_fn(|c| {
                self.requantizers[c].to_activation(
                    self.bias[c].wrapping_add(pixel[c]),
                    self.zero_point,
                    self.min,
                    self.max,
                )
            })
        })
    }

    /// Whether every shift is a right shift, every multiplier non-negative
    /// and the zero point and clamps `i16`s (all a valid blob has): the case
    /// the vector requantization handles.
    pub fn vectorizable(&self) -> bool {
        self.vectorizable
    }
}

mod sealed {
    pub trait Sealed {}
}

/// The target's own multiply-accumulate, [`dot_2x2`].
pub struct Baseline;
impl sealed::Sealed for Baseline {}
impl Mac for Baseline {
    #[inline(always)]
    fn dot_2x2(columns: &Columns, depth: usize, w0: &[u8], w1: &[u8]) -> [i32; 4] {
        dot_2x2(columns, depth, w0, w1)
    }
}

/// A loop nest to run with [`with_vector_extensions`]. `run` must be
/// `#[inline(always)]`, and so must everything it calls that should be
/// vectorized: only code inlined into the dispatching function is compiled
/// with the extension.
pub trait Kernel {
    /// What the kernel returns.
    type Output;
    /// Runs it with the multiply-accumulate `M`.
    fn run<M: Mac>(self) -> Self::Output;
}

/// Runs `kernel` compiled for the best vector extension this host has: with
/// the `std` feature on x86-64, AVX2 when the CPU reports it (`vpmaddwd` on
/// 16 int16 lanes), with AVX-VNNI too where it has that (`vpdpwssd`), else
/// the baseline. Both compute the same integer sums,
/// so the results are the same bit for bit.
#[inline(always)]
pub fn with_vector_extensions<K: Kernel>(kernel: K) -> K::Output {
    #[cfg(all(not(eomap_dsp), feature = "std", target_arch = "x86_64"))]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("avxvnni") {
            // SAFETY: the CPU has AVX2 and AVX-VNNI (checked just above), the
            // one requirement of calling a function compiled with them.
            return unsafe { avx2::run_vnni(kernel) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above), the one
            // requirement of calling a function compiled with it.
            return unsafe { avx2::run(kernel) };
        }
    }
    kernel.run::<Baseline>()
}

#[cfg(all(not(eomap_dsp), feature = "std", target_arch = "x86_64"))]
mod avx2 {
    use super::{Columns, Kernel, Mac, Quad, HALVES};
    use core::arch::x86_64::*;

    /// Runs a kernel compiled with AVX2, handing it [`Avx2`].
    #[target_feature(enable = "avx2")]
    pub fn run<K: Kernel>(kernel: K) -> K::Output {
        kernel.run::<Avx2>()
    }

    /// Runs a kernel compiled with AVX2 and AVX-VNNI, handing it [`Vnni`].
    #[target_feature(enable = "avx2,avxvnni")]
    pub fn run_vnni<K: Kernel>(kernel: K) -> K::Output {
        kernel.run::<Vnni>()
    }

    /// The [`Mac`] of a type that only its run function (which needs the
    /// type's features to be called) instantiates kernels with, so every
    /// `unsafe` call below runs on a CPU that has them; `$tile` is its 4x2 tile.
    macro_rules! vector_mac {
        ($ty:ident, $tile:ident) => {
            impl super::sealed::Sealed for $ty {}
            impl Mac for $ty {
                const QUADS: bool = true;

                #[inline(always)]
                fn dot_2x2(columns: &Columns, depth: usize, w0: &[u8], w1: &[u8]) -> [i32; 4] {
                    // SAFETY: the type is private to this module and only its
                    // run function, which needs the features, instantiates kernels with it.
                    unsafe { dot_2x2(columns, depth, w0, w1) }
                }

                #[inline(always)]
                fn tile_4x2(columns: &Columns, depth: usize, w: [&[u8]; 4], q: &Quad) -> [[i16; 4]; 2] {
                    // SAFETY: as for `dot_2x2` above.
                    unsafe { $tile(columns, depth, w, q) }
                }

                #[inline(always)]
                fn add_tabulated(t: &super::Tabulated, a: &[i16], b: &[i16], out: &mut [i16]) {
                    // SAFETY: as for `dot_2x2` above.
                    unsafe { add_tabulated(t, a, b, out) }
                }
            }
        };
    }

    /// AVX2 with the 4x2 tile accumulating by AVX-VNNI. Only [`run_vnni`]
    /// names it, so it only runs on a CPU that has both.
    pub struct Vnni;
    vector_mac!(Vnni, tile_4x2_vnni);

    /// [`super::dot_2x2`] and the 4x2 tile with AVX2. Only [`run`] names it,
    /// so it only runs on a CPU that has AVX2.
    pub struct Avx2;
    vector_mac!(Avx2, tile_4x2);

    /// [`Mac::tile_4x2`]: eight `vpmaddwd` accumulators (4 channels × 2
    /// pixels) per 16 reduction indices, then the sums requantized eight at a
    /// time ([`requantize8`]) when the quad allows it.
    macro_rules! tile_4x2_body {
        ($columns:ident, $depth:ident, $w:ident, $q:ident, $madd:expr) => {{
            let (columns, depth, w, q) = ($columns, $depth, $w, $q);
            let depth = w.iter().fold(depth.min(HALVES / 2), |d, w| d.min(w.len() / 2));
            let (col0, col1) = columns.halves.split_at(HALVES / 2);
            let steps = depth / 16;
            let mut acc = [[_mm256_setzero_si256(); 2]; 4];
            for i in 0..steps {
                let at = 16 * i;
                // SAFETY: `at + 16 <= depth`: halves `at..at + 16` are within both
                // columns (HALVES / 2 each) and bytes `2 at..2 at + 32` within all
                // four weight rows (`2 · depth <= len`, checked above); unaligned loads.
                let (x0, x1) = unsafe {
                    (
                        _mm256_loadu_si256(col0.as_ptr().add(at).cast()),
                        _mm256_loadu_si256(col1.as_ptr().add(at).cast()),
                    )
                };
                for (a, w) in acc.iter_mut().zip(w) {
                    // SAFETY: as above.
                    let u = unsafe { _mm256_loadu_si256(w.as_ptr().add(2 * at).cast()) };
                    a[0] = $madd(a[0], u, x0);
                    a[1] = $madd(a[1], u, x1);
                }
            }
            // Per pixel, three `vphaddd` leave each channel's sum of lanes 0..4
            // in the low half and of lanes 4..8 in the high half.
            let reduce = |p: usize| {
                let h = _mm256_hadd_epi32(
                    _mm256_hadd_epi32(acc[0][p], acc[1][p]),
                    _mm256_hadd_epi32(acc[2][p], acc[3][p]),
                );
                _mm_add_epi32(_mm256_castsi256_si128(h), _mm256_extracti128_si256::<1>(h))
            };
            let (mut p0, mut p1) = (reduce(0), reduce(1));
            let mut k = 16 * steps;
            if depth - k >= 8 {
                // SAFETY: `k + 8 <= depth`, within the columns and weights as above.
                let (x0, x1) = unsafe {
                    (
                        _mm_loadu_si128(col0.as_ptr().add(k).cast()),
                        _mm_loadu_si128(col1.as_ptr().add(k).cast()),
                    )
                };
                // SAFETY: as above; bytes `2k..2k + 16` of each weight row.
                let u = w.map(|w| unsafe { _mm_loadu_si128(w.as_ptr().add(2 * k).cast()) });
                let t0 = [0, 1, 2, 3].map(|c| _mm_madd_epi16(u[c], x0));
                let t1 = [0, 1, 2, 3].map(|c| _mm_madd_epi16(u[c], x1));
                let sum4 = |t: [__m128i; 4]| _mm_hadd_epi32(_mm_hadd_epi32(t[0], t[1]), _mm_hadd_epi32(t[2], t[3]));
                p0 = _mm_add_epi32(p0, sum4(t0));
                p1 = _mm_add_epi32(p1, sum4(t1));
                k += 8;
            }
            if k < depth || !q.vectorizable() {
                let mut sums = [[0i32; 4]; 2];
                // SAFETY: each row of `sums` has room for 4 lanes.
                unsafe {
                    _mm_storeu_si128(sums[0].as_mut_ptr().cast(), p0);
                    _mm_storeu_si128(sums[1].as_mut_ptr().cast(), p1);
                }
                for k in k..depth {
                    let (x, y) = (col0[k] as i32, col1[k] as i32);
                    for (c, w) in w.iter().enumerate() {
                        let v = super::weight(w, k);
                        sums[0][c] = sums[0][c].wrapping_add(v * x);
                        sums[1][c] = sums[1][c].wrapping_add(v * y);
                    }
                }
                return q.requantize(sums);
            }
            requantize8(_mm256_set_m128i(p1, p0), q)
        }};
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    fn tile_4x2(columns: &Columns, depth: usize, w: [&[u8]; 4], q: &Quad) -> [[i16; 4]; 2] {
        tile_4x2_body!(columns, depth, w, q, |a, u, x| _mm256_add_epi32(
            a,
            _mm256_madd_epi16(u, x)
        ))
    }

    /// [`tile_4x2`] with AVX-VNNI: `vpdpwssd` multiplies, adds pairs and
    /// accumulates in one instruction.
    #[target_feature(enable = "avx2,avxvnni")]
    #[inline]
    fn tile_4x2_vnni(columns: &Columns, depth: usize, w: [&[u8]; 4], q: &Quad) -> [[i16; 4]; 2] {
        tile_4x2_body!(columns, depth, w, q, |a, u, x| _mm256_dpwssd_avx_epi32(a, u, x))
    }

    /// [`Quad::requantize`] on eight lanes `[pixel 0: c0..c3, pixel 1: c0..c3]`
    /// for a [`Quad::vectorizable`] quad, step by step as [`crate::quant::Requantizer::apply`]:
    /// the bias added (wrapping), the doubling high multiply as
    /// `(x · m + 2^30) >> 31` on 64-bit even and odd lanes (no `MIN · MIN`:
    /// multipliers are non-negative), the rounding right shift with its
    /// remainder test, then the zero point and the clamp (the value is first
    /// clamped to ±2^16, which cannot change the int8 result and keeps the
    /// add from overflowing, as `saturating_add` would not either).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn requantize8(sums: __m256i, q: &Quad) -> [[i16; 4]; 2] {
        // SAFETY: each array holds the 4 lanes read.
        let lanes = |v: &[i32; 4]| _mm256_broadcastsi128_si256(unsafe { _mm_loadu_si128(v.as_ptr().cast()) });
        let bias = lanes(&q.bias);
        let [multiplier, right, mask] = [lanes(&q.lanes[0]), lanes(&q.lanes[1]), lanes(&q.lanes[2])];
        let x = _mm256_add_epi32(sums, bias);
        let v = to_lanes(x, multiplier, right, mask, q.zero_point, [q.min, q.max]);
        [
            [v[0] as i16, v[1] as i16, v[2] as i16, v[3] as i16],
            [v[4] as i16, v[5] as i16, v[6] as i16, v[7] as i16],
        ]
    }

    /// `Requantizer::to_activation` on eight lanes with per-lane multiplier
    /// (non-negative), right shift and remainder mask, no left shift, and
    /// zero point and clamps inside `i16` (see [`requantize8`]).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn to_lanes(
        x: __m256i,
        multiplier: __m256i,
        right: __m256i,
        mask: __m256i,
        zero_point: i32,
        [min, max]: [i32; 2],
    ) -> [i32; 8] {
        let round = _mm256_set1_epi64x(1 << 30);
        let even = _mm256_srli_epi64::<31>(_mm256_add_epi64(_mm256_mul_epi32(x, multiplier), round));
        let odd = _mm256_add_epi64(
            _mm256_mul_epi32(_mm256_srli_epi64::<32>(x), _mm256_srli_epi64::<32>(multiplier)),
            round,
        );
        // Bits 31..63 of each product: the even lanes' low words, the odd lanes' moved up.
        let high = _mm256_blend_epi32::<0b1010_1010>(even, _mm256_slli_epi64::<1>(odd));
        let remainder = _mm256_and_si256(high, mask);
        // threshold = (mask >> 1) + (high < 0); `cmpgt` gives −1 for true.
        let threshold = _mm256_sub_epi32(
            _mm256_srai_epi32::<1>(mask),
            _mm256_cmpgt_epi32(_mm256_setzero_si256(), high),
        );
        let shifted = _mm256_sub_epi32(_mm256_srav_epi32(high, right), _mm256_cmpgt_epi32(remainder, threshold));
        // ±2^16 cannot change an output clamped inside i16 with an i16 zero point.
        let bound = _mm256_set1_epi32(1 << 16);
        let limited = _mm256_min_epi32(
            _mm256_max_epi32(shifted, _mm256_sub_epi32(_mm256_setzero_si256(), bound)),
            bound,
        );
        let out = _mm256_add_epi32(limited, _mm256_set1_epi32(zero_point));
        let out = _mm256_min_epi32(_mm256_max_epi32(out, _mm256_set1_epi32(min)), _mm256_set1_epi32(max));
        let mut v = [0i32; 8];
        // SAFETY: `v` has room for the 8 lanes.
        unsafe { _mm256_storeu_si256(v.as_mut_ptr().cast(), out) };
        v
    }

    /// [`Mac::add_tabulated`] with AVX2: eight elements at a time, both
    /// tables read with `vpgatherdd`, the sum requantized by [`to_lanes`];
    /// the last `len % 8` elements (and sums that [`super::Tabulated::vectorizable`]
    /// refuses) by the scalar definition.
    #[target_feature(enable = "avx2")]
    pub fn add_tabulated(t: &super::Tabulated, a: &[i16], b: &[i16], out: &mut [i16]) {
        let len = a.len().min(b.len()).min(out.len());
        let mut done = 0;
        if t.vectorizable() {
            let (m, _, right, mask) = t.sum.parts();
            let (m, right, mask) = (
                _mm256_set1_epi32(m),
                _mm256_set1_epi32(right as i32),
                _mm256_set1_epi32(mask),
            );
            let (low, high) = (_mm256_set1_epi32(-128), _mm256_set1_epi32(127));
            let bias = _mm256_set1_epi32(128);
            // An input clamped to int8, then its table index.
            let index = |v: __m256i| _mm256_add_epi32(_mm256_min_epi32(_mm256_max_epi32(v, low), high), bias);
            for ((a8, b8), o8) in a.chunks_exact(8).zip(b.chunks_exact(8)).zip(out.chunks_exact_mut(8)) {
                // SAFETY: 8 values (16 bytes) of each chunk are read; every gathered
                // index is in 0..=255 (clamped just above), inside the 256-entry tables.
                let (sa, sb) = unsafe {
                    let xa = index(_mm256_cvtepi16_epi32(_mm_loadu_si128(a8.as_ptr().cast())));
                    let xb = index(_mm256_cvtepi16_epi32(_mm_loadu_si128(b8.as_ptr().cast())));
                    (
                        _mm256_i32gather_epi32::<4>(t.a.as_ptr(), xa),
                        _mm256_i32gather_epi32::<4>(t.b.as_ptr(), xb),
                    )
                };
                let v = to_lanes(_mm256_add_epi32(sa, sb), m, right, mask, t.zero_point, [-128, 127]);
                for (o, v) in o8.iter_mut().zip(v) {
                    *o = v as i16;
                }
                done += 8;
            }
        }
        for ((o, &x), &y) in out[done..len].iter_mut().zip(&a[done..len]).zip(&b[done..len]) {
            *o = t.one(x, y);
        }
    }

    /// 16 int16 columns × 16 int16 weights per step: `vpmaddwd` multiplies
    /// and adds pairs, four accumulators of
    /// eight `i32` lanes, summed across lanes at the end; then one 8-wide
    /// step if 8 indices remain (every spec depth is a multiple of 8) and
    /// the rest in scalar code. Integer sums in any order: the same result as
    /// [`super::dot_2x2_portable`].
    #[target_feature(enable = "avx2")]
    fn dot_2x2(columns: &Columns, depth: usize, w0: &[u8], w1: &[u8]) -> [i32; 4] {
        let depth = depth.min(w0.len() / 2).min(w1.len() / 2).min(HALVES / 2);
        let (col0, col1) = columns.halves.split_at(HALVES / 2);
        let steps = depth / 16;
        let (mut a00, mut a01, mut a10, mut a11) = (
            _mm256_setzero_si256(),
            _mm256_setzero_si256(),
            _mm256_setzero_si256(),
            _mm256_setzero_si256(),
        );
        for i in 0..steps {
            let at = 16 * i;
            // SAFETY: `at + 16 <= depth`: halves `at..at + 16` within `col0`, `col1`
            // (HALVES / 2 each), bytes `2 at..2 at + 32` within `w0` and `w1`
            // (`2 · depth <= len`, checked above); unaligned loads.
            let (x0, x1, u, v) = unsafe {
                (
                    _mm256_loadu_si256(col0.as_ptr().add(at).cast()),
                    _mm256_loadu_si256(col1.as_ptr().add(at).cast()),
                    _mm256_loadu_si256(w0.as_ptr().add(2 * at).cast()),
                    _mm256_loadu_si256(w1.as_ptr().add(2 * at).cast()),
                )
            };
            a00 = _mm256_add_epi32(a00, _mm256_madd_epi16(u, x0));
            a01 = _mm256_add_epi32(a01, _mm256_madd_epi16(u, x1));
            a10 = _mm256_add_epi32(a10, _mm256_madd_epi16(v, x0));
            a11 = _mm256_add_epi32(a11, _mm256_madd_epi16(v, x1));
        }
        // Across lanes: three `vphaddd` and one add give [a00, a01, a10, a11].
        let sums = _mm256_hadd_epi32(_mm256_hadd_epi32(a00, a01), _mm256_hadd_epi32(a10, a11));
        let mut total = _mm_add_epi32(_mm256_castsi256_si128(sums), _mm256_extracti128_si256::<1>(sums));
        let mut k = 16 * steps;
        if depth - k >= 8 {
            // SAFETY: `k + 8 <= depth`, within the columns and weights as above.
            let (x0, x1, u, v) = unsafe {
                (
                    _mm_loadu_si128(col0.as_ptr().add(k).cast()),
                    _mm_loadu_si128(col1.as_ptr().add(k).cast()),
                    _mm_loadu_si128(w0.as_ptr().add(2 * k).cast()),
                    _mm_loadu_si128(w1.as_ptr().add(2 * k).cast()),
                )
            };
            let (t00, t01) = (_mm_madd_epi16(u, x0), _mm_madd_epi16(u, x1));
            let (t10, t11) = (_mm_madd_epi16(v, x0), _mm_madd_epi16(v, x1));
            let tail = _mm_hadd_epi32(_mm_hadd_epi32(t00, t01), _mm_hadd_epi32(t10, t11));
            total = _mm_add_epi32(total, tail);
            k += 8;
        }
        let mut acc = [0i32; 4];
        // SAFETY: `acc` has room for the 4 lanes.
        unsafe { _mm_storeu_si128(acc.as_mut_ptr().cast(), total) };
        super::accumulate_2x2(&mut acc, columns, w0, w1, k..depth);
        acc
    }
}

/// Weight `k` of a row of little-endian `i16` weights (0 past the end).
#[inline(always)]
fn weight(row: &[u8], k: usize) -> i32 {
    match row.get(2 * k..2 * k + 2) {
        Some(&[a, b]) => i16::from_le_bytes([a, b]) as i32,
        _ => 0,
    }
}

/// The safe path, for any layout: one reduction index at a time.
pub fn dot_2x2_portable(columns: &Columns, depth: usize, w0: &[u8], w1: &[u8]) -> [i32; 4] {
    let mut acc = [0i32; 4];
    accumulate_2x2(&mut acc, columns, w0, w1, 0..depth);
    acc
}

/// Adds reduction indices `ks` to a 2x2 tile's sums one by one (the
/// portable path, and the tails the vector paths leave).
#[inline(always)]
fn accumulate_2x2(acc: &mut [i32; 4], columns: &Columns, w0: &[u8], w1: &[u8], ks: core::ops::Range<usize>) {
    for k in ks {
        let (a, b) = (columns.get(0, k), columns.get(1, k));
        let (u, v) = (weight(w0, k), weight(w1, k));
        acc[0] = acc[0].wrapping_add(u * a);
        acc[1] = acc[1].wrapping_add(u * b);
        acc[2] = acc[2].wrapping_add(v * a);
        acc[3] = acc[3].wrapping_add(v * b);
    }
}

/// The safe path shaped for the autovectorizer (columns in reduction order):
/// one plain `i16 × i16 → i32` sum per output, the pattern LLVM turns into
/// widening multiply-adds (`pmaddwd`).
#[cfg(not(eomap_dsp))]
#[inline(always)]
fn dot_2x2_vectorizable(columns: &Columns, depth: usize, w0: &[u8], w1: &[u8]) -> [i32; 4] {
    let depth = depth.min(w0.len() / 2).min(w1.len() / 2).min(HALVES / 2);
    let (col0, col1) = columns.halves.split_at(HALVES / 2);
    let (a, b) = (&col0[..depth], &col1[..depth]);
    let (w0, w1) = (&w0[..2 * depth], &w1[..2 * depth]);
    let dot = |c: &[i16], w: &[u8]| {
        c.iter().zip(w.chunks_exact(2)).fold(0i32, |s, (&x, w)| {
            s.wrapping_add(x as i32 * i16::from_le_bytes([w[0], w[1]]) as i32)
        })
    };
    [dot(a, w0), dot(b, w0), dot(a, w1), dot(b, w1)]
}

#[cfg(eomap_dsp)]
mod dsp {
    use super::{Columns, Window, GROUP};

    /// One group of four reduction indices for the 2x2 tile: the `i16`
    /// weight words of channel 0 (`[w0]`, two words) and channel 1 (`[w1]`)
    /// against the four column words at `[c]` (pixel 0's two, then pixel
    /// 1's), eight `SMLAD`s; `w0`, `w1` advance by 8 bytes and `c` by 16.
    /// `$load` loads a pair of weight words: one `LDRD` (13 instructions a
    /// group) where the weights are 4-byte aligned, two `LDR`s (15) elsewhere.
    macro_rules! group {
        ($load0:literal, $load1:literal) => {
            concat!(
                "ldrd {x0}, {x1}, [{c}]\n",
                $load0,
                "smlad {a00}, {t0}, {x0}, {a00}\n",
                "smlad {a00}, {t1}, {x1}, {a00}\n",
                "ldrd {x0}, {x1}, [{c}, #8]\n",
                "smlad {a01}, {t0}, {x0}, {a01}\n",
                "smlad {a01}, {t1}, {x1}, {a01}\n",
                $load1,
                "smlad {a11}, {t0}, {x0}, {a11}\n",
                "smlad {a11}, {t1}, {x1}, {a11}\n",
                "ldrd {x0}, {x1}, [{c}], #16\n",
                "smlad {a10}, {t0}, {x0}, {a10}\n",
                "smlad {a10}, {t1}, {x1}, {a10}\n",
            )
        };
    }

    /// The `LDRD` loads of [`group`].
    macro_rules! aligned {
        () => {
            group!("ldrd {t0}, {t1}, [{w0}], #8\n", "ldrd {t0}, {t1}, [{w1}], #8\n")
        };
    }

    /// The `LDR` loads of [`group`].
    macro_rules! unaligned {
        () => {
            group!(
                "ldr {t0}, [{w0}], #4\nldr {t1}, [{w0}], #4\n",
                "ldr {t0}, [{w1}], #4\nldr {t1}, [{w1}], #4\n"
            )
        };
    }

    /// A loop of `$n` iterations of the given groups over the tile's registers.
    macro_rules! tile_loop {
        ($n:expr, $w0:ident, $w1:ident, $c:ident, $acc:ident, $($body:tt)*) => {
            core::arch::asm!(
                "2:",
                $($body)*
                "subs {n}, {n}, #1",
                "bne 2b",
                w0 = inout(reg) $w0,
                w1 = inout(reg) $w1,
                c = inout(reg) $c,
                n = inout(reg) $n => _,
                a00 = inout(reg) $acc[0],
                a01 = inout(reg) $acc[1],
                a10 = inout(reg) $acc[2],
                a11 = inout(reg) $acc[3],
                t0 = out(reg) _,
                t1 = out(reg) _,
                x0 = out(reg) _,
                x1 = out(reg) _,
                options(nostack, readonly),
            )
        };
    }

    /// [`super::copy_run`] in assembly: 5 instructions per four values.
    #[inline(always)]
    pub fn copy_run(dst: &mut [i16], src: &[i16]) {
        let groups = (src.len() / GROUP).min((dst.len() + GROUP) / (2 * GROUP));
        if groups == 0 || !(dst.as_ptr() as usize).is_multiple_of(4) {
            return super::copy_run_portable(dst, src);
        }
        // SAFETY: `groups` iterations; iteration g reads the two (possibly
        // unaligned, allowed for LDR) words at `src + 8g` bytes, inside `src`
        // since `4 · groups <= src.len()` values, and writes the two words at
        // `dst + 16g` bytes, i.e. halves `8g..8g + 4`, inside `dst` since
        // `8 · (groups - 1) + 4 <= dst.len()` halves, and 4-aligned as STRD
        // needs (checked above; `16g` keeps it). `dst` is a unique borrow, so
        // nothing else sees the writes. No stack; the loop clobbers the flags.
        unsafe {
            core::arch::asm!(
                "2:",
                "ldr {a}, [{s}], #4",
                "ldr {b}, [{s}], #4",
                "strd {a}, {b}, [{d}], #16",
                "subs {n}, {n}, #1",
                "bne 2b",
                s = inout(reg) src.as_ptr() => _,
                d = inout(reg) dst.as_mut_ptr() => _,
                n = inout(reg) groups => _,
                a = out(reg) _,
                b = out(reg) _,
                options(nostack),
            );
        }
    }

    /// [`super::Columns::put_window`] on the DSP layout, for windows whose
    /// runs are whole groups (`k_stride`, `k_offset`, `run` multiples of 4):
    /// per run, an assembly loop of 9 instructions per four values of each
    /// pixel; the caller has checked the bounds (see `put_window`).
    #[inline(always)]
    pub fn copy_window(halves: &mut [i16; super::HALVES], src: &[i16], w: &Window) {
        let groups = w.run / GROUP;
        if groups == 0 {
            return;
        }
        let step = 2 * w.pixel_step;
        for r in 0..w.rows {
            for t in 0..w.taps {
                let at = w.start + r * w.row_stride + t * w.tap_stride;
                let k = (r * w.taps + t) * w.k_stride + w.k_offset;
                // With k a multiple of 4, group k / 4 starts at half 8 · k / 4 = 2k.
                let (a, d) = (src.as_ptr().wrapping_add(at), halves.as_mut_ptr().wrapping_add(2 * k));
                // SAFETY: `put_window` checked `at + pixel_step + run <= src.len()`
                // for the last row and tap (so for every one: strides are
                // non-negative) and `k + run <= HALVES / 2`. Iteration g reads the
                // (possibly unaligned, allowed for LDR) words at `a + 8g`, `+ 4`
                // bytes and the same `step` bytes (`pixel_step` values) further on,
                // inside `src` as `4g + 4 <= run`, and writes the four words at
                // `d + 16g` bytes, halves `2k + 8g .. + 8 <= 2 (k + run) <= HALVES`,
                // inside `halves` (a unique borrow) and 4-aligned (`halves` is
                // 8-aligned, 2k is a multiple of 8 halves) as STRD needs. No stack;
                // the loop clobbers the flags.
                unsafe {
                    core::arch::asm!(
                        "2:",
                        "ldr {x}, [{s}, {step}]",
                        "add {p}, {s}, {step}",
                        "ldr {y}, [{p}, #4]",
                        "strd {x}, {y}, [{d}, #8]",
                        "ldr {y}, [{s}, #4]",
                        "ldr {x}, [{s}], #8",
                        "strd {x}, {y}, [{d}], #16",
                        "subs {n}, {n}, #1",
                        "bne 2b",
                        s = inout(reg) a => _,
                        d = inout(reg) d => _,
                        n = inout(reg) groups => _,
                        step = in(reg) step,
                        p = out(reg) _,
                        x = out(reg) _,
                        y = out(reg) _,
                        options(nostack),
                    );
                }
            }
        }
    }

    /// [`super::dot_2x2`] with `SMLAD`: whole groups in assembly, the tail in Rust.
    #[inline]
    pub fn dot_2x2(columns: &Columns, depth: usize, w0: &[u8], w1: &[u8]) -> [i32; 4] {
        let depth = depth.min(w0.len() / 2).min(w1.len() / 2).min(columns.halves.len() / 2);
        let groups = depth / GROUP;
        let mut acc = [0i32; 4];
        if groups > 0 {
            let (quads, rest) = (groups / 4, groups % 4);
            let (mut p0, mut p1, mut c) = (w0.as_ptr(), w1.as_ptr(), columns.halves.as_ptr());
            let aligned = (p0 as usize | p1 as usize).is_multiple_of(4);
            // SAFETY: the loops run `4 · quads + rest = groups` groups; group g
            // reads the words at `c + 16g + {0, 4, 8, 12}` (two GROUP halves of
            // each pixel: inside `halves`, since `2 · GROUP · groups <= 2 · depth
            // <= halves.len()`, and 4-aligned as LDRD needs, since `Columns` is
            // 8-aligned and 16g is a multiple of 4), and the 8 bytes at
            // `w0 + 8g` and at `w1 + 8g`, inside `w0` and `w1` since
            // `2 · GROUP · groups <= 2 · depth <= len`: with LDRD only when both
            // are 4-aligned (checked just above; 8g keeps it), else with LDR,
            // which the Cortex-M4/M7 allow unaligned. The loops write only the
            // registers they name, touch no stack, and clobber the flags.
            unsafe {
                match (aligned, quads > 0) {
                    (true, true) => tile_loop!(quads, p0, p1, c, acc, aligned!(), aligned!(), aligned!(), aligned!(),),
                    (false, true) => {
                        tile_loop!(
                            quads,
                            p0,
                            p1,
                            c,
                            acc,
                            unaligned!(),
                            unaligned!(),
                            unaligned!(),
                            unaligned!(),
                        )
                    }
                    _ => {}
                }
                match (aligned, rest > 0) {
                    (true, true) => tile_loop!(rest, p0, p1, c, acc, aligned!(),),
                    (false, true) => tile_loop!(rest, p0, p1, c, acc, unaligned!(),),
                    _ => {}
                }
            }
            // The pointers end past the groups; nothing reads them after the loops.
            let _ = (p0, p1, c);
        }
        for k in groups * GROUP..depth {
            let (a, b) = (columns.get(0, k), columns.get(1, k));
            let (u, v) = (super::weight(w0, k), super::weight(w1, k));
            acc[0] = acc[0].wrapping_add(u * a);
            acc[1] = acc[1].wrapping_add(u * b);
            acc[2] = acc[2].wrapping_add(v * a);
            acc[3] = acc[3].wrapping_add(v * b);
        }
        acc
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fill(seed: u32, depth: usize) -> (Columns, [u8; 2 * MAX_DEPTH], [u8; 2 * MAX_DEPTH]) {
        let mut state = seed | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state
        };
        let mut columns = Columns::new();
        for p in 0..2 {
            for k in 0..depth {
                columns.put(p, k, (next() % 4095) as i16 - 2047);
            }
        }
        // Any i16 weights: the kernels are exact for all of them.
        let (mut w0, mut w1) = ([0u8; 2 * MAX_DEPTH], [0u8; 2 * MAX_DEPTH]);
        w0.iter_mut().chain(w1.iter_mut()).for_each(|w| *w = next() as u8);
        (columns, w0, w1)
    }

    #[test]
    fn dot_equals_the_portable_path_at_every_depth() {
        struct Dot<'a>(&'a Columns, usize, &'a [u8], &'a [u8]);
        impl Kernel for Dot<'_> {
            type Output = [i32; 4];
            fn run<M: Mac>(self) -> [i32; 4] {
                M::dot_2x2(self.0, self.1, self.2, self.3)
            }
        }
        for depth in 0..=MAX_DEPTH {
            let (columns, w0, w1) = fill(depth as u32 + 7, depth);
            let portable = dot_2x2_portable(&columns, depth, &w0, &w1);
            assert_eq!(dot_2x2(&columns, depth, &w0, &w1), portable, "depth {depth}");
            // The host's vector extension (AVX2 where the CPU has it), as inference uses it.
            let vector = with_vector_extensions(Dot(&columns, depth, &w0, &w1));
            assert_eq!(vector, portable, "depth {depth}");
        }
    }

    /// Every multiply-accumulate this host can run (AVX2, AVX2 with
    /// AVX-VNNI, the baseline), on 4x2 tiles at every depth with random
    /// weights and requantizers, against the portable sums requantized by
    /// the scalar definition.
    #[test]
    fn every_host_tile_equals_the_portable_path() {
        struct Tile<'a>(&'a Columns, usize, [&'a [u8]; 4], &'a Quad);
        impl Kernel for Tile<'_> {
            type Output = [[i16; 4]; 2];
            fn run<M: Mac>(self) -> [[i16; 4]; 2] {
                M::tile_4x2(self.0, self.1, self.2, self.3)
            }
        }
        let mut ran = 0;
        for depth in 0..=MAX_DEPTH {
            let (columns, w0, w1) = fill(depth as u32 * 3 + 1, depth);
            let (_, w2, w3) = fill(depth as u32 * 5 + 2, depth);
            let w = [&w0[..], &w1[..], &w2[..], &w3[..]];
            let shift = -((depth % 20) as i32) - 2;
            let q = Quad::new(
                [depth as i32 * 97 - 20_000, 7, -300, 123_456],
                [0, 1, 2, 3].map(|c| Requantizer::new((1 << 30) + c * 99_991 + depth as i32, shift)),
                depth as i32 % 200 - 100,
                // int8 and 12-bit clamps, with and without a ReLU.
                [
                    if depth % 2 == 0 {
                        -2048
                    } else {
                        depth as i32 % 200 - 100
                    },
                    if depth % 3 == 0 { 127 } else { 2047 },
                ],
            );
            let [a00, a01, a10, a11] = dot_2x2_portable(&columns, depth, w[0], w[1]);
            let [b00, b01, b10, b11] = dot_2x2_portable(&columns, depth, w[2], w[3]);
            let expected = q.requantize([[a00, a10, b00, b10], [a01, a11, b01, b11]]);
            assert_eq!(
                Baseline::tile_4x2(&columns, depth, w, &q),
                expected,
                "baseline, depth {depth}"
            );
            assert_eq!(
                with_vector_extensions(Tile(&columns, depth, w, &q)),
                expected,
                "depth {depth}"
            );
            #[cfg(all(not(eomap_dsp), feature = "std", target_arch = "x86_64"))]
            {
                if std::is_x86_feature_detected!("avx2") {
                    // SAFETY: AVX2 is present (checked).
                    assert_eq!(
                        unsafe { avx2::run(Tile(&columns, depth, w, &q)) },
                        expected,
                        "avx2 {depth}"
                    );
                    ran += 1;
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("avxvnni") {
                    // SAFETY: AVX2 and AVX-VNNI are present (checked).
                    assert_eq!(
                        unsafe { avx2::run_vnni(Tile(&columns, depth, w, &q)) },
                        expected,
                        "vnni {depth}"
                    );
                    ran += 1;
                }
            }
        }
        // Where the host has the extensions, say how many tiles ran on them.
        #[cfg(feature = "std")]
        std::println!("vector tiles checked: {ran}");
        let _ = ran;
    }

    #[test]
    fn copied_runs_equal_the_portable_path() {
        let src: [i16; 16] = [-2048, -1, 0, 1, 2047, 5, -7, 9, 33, -90, 64, -64, 2, 3, 4, 5];
        // 28 halves: the last group has only its own 4.
        let (mut fast, mut slow) = ([7i16; 28], [7i16; 28]);
        copy_run(&mut fast, &src);
        copy_run_portable(&mut slow, &src);
        assert_eq!(fast, slow);
        assert_eq!(&slow[..8], &[-2048, -1, 0, 1, 7, 7, 7, 7]);
        assert_eq!(slow[24..], [2, 3, 4, 5]);
    }

    #[test]
    fn every_run_lands_where_single_puts_do() {
        assert_eq!(check_columns(), MAX_DEPTH + 4);
    }

    #[test]
    fn runs_and_zeros_land_where_single_puts_do() {
        let src: [i16; 12] = [-2048, -1, 0, 1, 2047, 5, -7, 9, 33, -90, 64, -64];
        for k in [0, 3, 4, 8] {
            let (mut run, mut one) = (Columns::new(), Columns::new());
            for p in 0..2 {
                run.put_run(p, k, &src);
                for (i, &v) in src.iter().enumerate() {
                    one.put(p, k + i, v);
                }
            }
            assert_eq!(run.halves, one.halves, "k {k}");
            run.put_zeros(1, k, src.len());
            for (i, &v) in src.iter().enumerate() {
                assert_eq!(run.get(1, k + i), 0);
                assert_eq!(run.get(0, k + i), v as i32);
            }
        }
    }
}
