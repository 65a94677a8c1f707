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
//!   which unpacks int8 weights with `SXTB16`, does 20). At the spec's five
//!   reduction depths the tile is unrolled instead ([`dot_2x2_rows`]: 12 for
//!   16, no loop), and the interior pixel pairs of its single-input 3x3
//!   convolutions read their window straight from the input, without a
//!   gather ([`dot_2x2_window`]); the tile's requantization is assembly too
//!   ([`Mac::requantize_pair`]). Stable Rust has no `__smlad`, and LLVM does
//!   not form `SMLAD` from safe code here, hence `asm!`. The firmware checks
//!   each of these against its safe twin at start-up ([`check_requantize`],
//!   and its own `check_mac`), the digests of every map against the host's.
//! - **Everywhere else**: each pixel's column in reduction order, so that the
//!   safe loop of [`dot_2x2`] vectorizes; with the `std` feature on x86-64,
//!   [`with_vector_extensions`] runs the convolution, the additions and the
//!   gate compiled for AVX2 (with AVX-VNNI or AVX-512 VNNI where the CPU has
//!   them). There a convolution whose channels come in eights takes the
//!   wide tile ([`Mac::tile_wide`]): weights laid out once per call as
//!   eight channels' words per reduction pair ([`Mac::plan_wide`]), each
//!   column pair broadcast, the sums leaving the loop as a vector of eight
//!   channels (no reduction across lanes), and a row's interior pairs read
//!   straight from the inputs' [`Windows`] ([`Mac::tile_wide_windows`]),
//!   not gathered. The Cortex-M7 compiles none of it ([`Mac::WIDE`]).
//!
//! All compute the same integer sums in wrapping `i32` arithmetic, so the
//! result is the same on every target; [`dot_2x2_portable`] is the safe path
//! and is compiled everywhere, and the tests (on the host, and in the
//! firmware under QEMU) hold every other path to it bit for bit.
//!
//! One file per back end: `portable.rs` (safe, everywhere), `dsp.rs`
//! (`SMLAD`, Cortex-M), `avx2.rs` (AVX2, AVX-VNNI and AVX-512 VNNI, x86-64 with `std`);
//! this file holds what they share: the columns, the tiles' requantization
//! and the dispatch. `unsafe` is allowed in this folder only, each block
//! with its `SAFETY` comment.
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

impl Window {
    /// One past the last value read from the source (pixel 1's last run's
    /// end), saturating.
    pub fn source_end(&self) -> usize {
        let last_row = self.rows.max(1).saturating_sub(1).saturating_mul(self.row_stride);
        let last_tap = self.taps.max(1).saturating_sub(1).saturating_mul(self.tap_stride);
        self.start
            .saturating_add(last_row)
            .saturating_add(last_tap)
            .saturating_add(self.pixel_step)
            .saturating_add(self.run)
    }

    /// One past the last reduction index written, saturating.
    pub fn reduction_end(&self) -> usize {
        (self.rows.saturating_mul(self.taps).max(1) - 1)
            .saturating_mul(self.k_stride)
            .saturating_add(self.k_offset)
            .saturating_add(self.run)
    }
}

/// The [`Window`]s of every input of an interior pixel pair, in reduction
/// order: where its columns are, for a tile that reads them in place.
#[derive(Clone, Copy, Debug, Default)]
pub struct Windows<'i> {
    windows: [(&'i [i16], Window); 2],
    count: usize,
}

impl<'i> Windows<'i> {
    /// Adds input `src`'s window; false if there is no room or it reads past `src`.
    pub fn push(&mut self, src: &'i [i16], window: Window) -> bool {
        match self.windows.get_mut(self.count) {
            Some(slot) if window.source_end() <= src.len() && window.rows > 0 && window.taps > 0 => {
                *slot = (src, window);
                self.count += 1;
                true
            }
            _ => false,
        }
    }

    /// The windows pushed, each with its source.
    pub fn iter(&self) -> impl Iterator<Item = &(&'i [i16], Window)> {
        self.windows.iter().take(self.count)
    }

    /// Whether every window moved on by `pairs − 1` pixel pairs (start
    /// `2 (pairs − 1) · pixel_step` further) still reads inside its source.
    pub fn fit_for(&self, pairs: usize) -> bool {
        self.iter().all(|(src, w)| {
            let shift = pairs.saturating_sub(1).saturating_mul(2).saturating_mul(w.pixel_step);
            w.source_end().saturating_add(shift) <= src.len()
        })
    }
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
                copy_in_eights(dst, src);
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
        // Plain arithmetic, not `source_end`'s saturating one: this runs for
        // every interior pair on the Cortex-M7 (2 % of a map's instructions
        // measured), and the fields come from the convolution's own shapes.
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

/// `dst.copy_from_slice(src)` for equal lengths, eight values (16 bytes)
/// at a time: the spec's runs are whole eights, and a run of unknown length
/// would otherwise be a call to `memcpy` (11 % of the host's inference).
#[cfg_attr(eomap_dsp, allow(dead_code))]
#[inline(always)]
pub(crate) fn copy_in_eights(dst: &mut [i16], src: &[i16]) {
    let mut to = dst.chunks_exact_mut(8);
    let mut from = src.chunks_exact(8);
    for (d, s) in to.by_ref().zip(from.by_ref()) {
        d.copy_from_slice(s);
    }
    for (d, &s) in to.into_remainder().iter_mut().zip(from.remainder()) {
        *d = s;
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
        portable::copy_run_portable(dst, src)
    }
}

/// Self-check of the column writers on this target (used by the tests and
/// run by the firmware under QEMU, where the DSP layout is live): for every
/// start `k` and length up to [`MAX_DEPTH`], [`Columns::put_run`] and
/// [`Columns::put_zeros`] leave exactly what single [`Columns::put`]s do, for
/// both pixels, without touching anything else, and three
/// [`Columns::put_window`] shapes do too. Returns the number of cases
/// checked (`MAX_DEPTH + 4`), or 0 at the first difference. Never inlined:
/// its two [`Columns`] (7 KiB on the Cortex-M7) are on its own frame, gone
/// once it returns, not on its caller's for as long as the caller runs.
#[inline(never)]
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

/// `acc + Σ x_k · w_k` over the eight `i16` values packed two to a word in
/// `x` and in `w` (each word's low half first), in wrapping `i32`
/// arithmetic: one bin of the distributional head over a pixel's eight
/// channels. Four `SMLAD`s on the Cortex-M7
/// ([`dot8_words_portable`] says exactly what it sums).
#[inline(always)]
pub fn dot8_words(x: &[u32; 4], w: &[u32; 4], acc: i32) -> i32 {
    #[cfg(eomap_dsp)]
    {
        dsp::dot8_words(x, w, acc)
    }
    #[cfg(not(eomap_dsp))]
    {
        dot8_words_portable(x, w, acc)
    }
}

/// [`dot8_words`] by its definition: each word's two halves sign-extended
/// and multiplied, every product added to `acc`, wrapping.
#[inline(always)]
pub fn dot8_words_portable(x: &[u32; 4], w: &[u32; 4], acc: i32) -> i32 {
    let half = |v: u32, high: bool| (if high { v >> 16 } else { v }) as u16 as i16 as i32;
    x.iter().zip(w).fold(acc, |acc, (&x, &w)| {
        acc.wrapping_add(half(x, false).wrapping_mul(half(w, false)))
            .wrapping_add(half(x, true).wrapping_mul(half(w, true)))
    })
}

/// The wrapping sum of `bytes` read as little-endian `i16`s (an odd last
/// byte ignored): a convolution row's weight sum, which folds the input zero
/// point into its bias once per call. On the Cortex-M7 a word at a time,
/// both halves in one `SMLAD` with `0x0001_0001` (byte loads and sign
/// extensions cost 0.4 M instructions a map); [`sum_halves_portable`] is
/// the definition.
#[inline(always)]
pub fn sum_halves(bytes: &[u8]) -> i32 {
    #[cfg(eomap_dsp)]
    {
        dsp::sum_halves(bytes)
    }
    #[cfg(not(eomap_dsp))]
    {
        sum_halves_portable(bytes)
    }
}

/// [`sum_halves`] by its definition.
#[inline(always)]
pub fn sum_halves_portable(bytes: &[u8]) -> i32 {
    bytes
        .chunks_exact(2)
        .fold(0i32, |s, b| s.wrapping_add(i16::from_le_bytes([b[0], b[1]]) as i32))
}

/// Two `i16` packed as [`dot8_words`] reads them: `low` in the low half.
#[inline(always)]
pub const fn pack_pair(low: i16, high: i16) -> u32 {
    (low as u16 as u32) | ((high as u16 as u32) << 16)
}

/// [`dot_2x2`] of two output channels whose weight rows are adjacent:
/// `rows` holds channel 0's `2 · depth` bytes, then channel 1's (as a
/// blob stores them). On the Cortex-M7 the spec's depths then take a tile
/// unrolled for each, with both channels read through one pointer.
#[inline(always)]
pub fn dot_2x2_rows(columns: &Columns, depth: usize, rows: &[u8]) -> [i32; 4] {
    #[cfg(eomap_dsp)]
    {
        dsp::dot_2x2_rows(columns, depth, rows)
    }
    #[cfg(not(eomap_dsp))]
    {
        let (w0, w1) = rows.split_at(rows.len().min(2 * depth));
        dot_2x2(columns, depth, w0, w1)
    }
}

/// Whether [`dot_2x2_window`] reads interior windows of a `c`-channel input
/// of side `n` straight from the input on this target (on the Cortex-M7:
/// the spec's single-input 3x3 shapes), so the convolution need not gather
/// their columns.
#[inline(always)]
pub fn reads_windows(c: usize, n: usize) -> bool {
    #[cfg(eomap_dsp)]
    {
        dsp::reads_windows(c, n)
    }
    #[cfg(not(eomap_dsp))]
    {
        let _ = (c, n);
        false
    }
}

/// The 2x2 tile of an interior pixel pair of a 3x3, dilation-1 convolution
/// over one channels-last input, read straight from the input
/// ([`dot_2x2_window_portable`] says exactly what it sums). Where
/// [`reads_windows`] holds, the Cortex-M7's unrolled tile for the shape;
/// else the portable sum.
#[inline(always)]
pub fn dot_2x2_window(src: &[i16], c: usize, n: usize, rows: &[u8]) -> [i32; 4] {
    #[cfg(eomap_dsp)]
    {
        dsp::dot_2x2_window(src, c, n, rows)
    }
    #[cfg(not(eomap_dsp))]
    {
        dot_2x2_window_portable(src, c, n, rows)
    }
}

/// Channel pairs each [within half range](Pair::within_half_range),
/// checked once per convolution: what [`pairs_of_window`] and
/// [`pairs_of_columns`] take, so that their loops need not test it per tile.
#[derive(Clone, Copy, Debug)]
pub struct HalfRangePairs<'p>(&'p [Pair]);

impl<'p> HalfRangePairs<'p> {
    /// The pairs, if every one is within half range.
    pub fn new(pairs: &'p [Pair]) -> Option<Self> {
        pairs.iter().all(Pair::within_half_range).then_some(Self(pairs))
    }

    /// The pairs.
    pub fn pairs(&self) -> &'p [Pair] {
        self.0
    }
}

/// Every channel pair of one interior pixel pair read in place (each as
/// [`dot_2x2_window`] of the pair's `4 · 9 · c` weight bytes, `weights`
/// holding them one pair after another, then [`Mac::requantize_pair`]):
/// pixel 0's outputs into `px0`, pixel 1's into `px1`. On the Cortex-M7,
/// for the shapes [`reads_windows`] names, one loop compiled per shape,
/// with the shape's dispatch and the slices' lengths and alignment checked
/// once for the pixel pair, not on every tile. False, nothing written,
/// where the target has no such loop or the slices do not fit: then the
/// caller takes the pairs one by one.
#[inline(always)]
pub fn pairs_of_window(
    src: &[i16],
    c: usize,
    n: usize,
    weights: &[u8],
    pairs: HalfRangePairs<'_>,
    px0: &mut [i16],
    px1: &mut [i16],
) -> bool {
    #[cfg(eomap_dsp)]
    {
        dsp::pairs_of_window(src, c, n, weights, pairs.pairs(), px0, px1)
    }
    #[cfg(not(eomap_dsp))]
    {
        let _ = (src, c, n, weights, pairs, px0, px1);
        false
    }
}

/// [`pairs_of_window`] on gathered columns of reduction depth `depth`
/// (each pair as [`dot_2x2_rows`] of its `4 · depth` weight bytes): on the
/// Cortex-M7, one loop per depth of the spec.
#[inline(always)]
pub fn pairs_of_columns(
    columns: &Columns,
    depth: usize,
    weights: &[u8],
    pairs: HalfRangePairs<'_>,
    px0: &mut [i16],
    px1: &mut [i16],
) -> bool {
    #[cfg(eomap_dsp)]
    {
        dsp::pairs_of_columns(columns, depth, weights, pairs.pairs(), px0, px1)
    }
    #[cfg(not(eomap_dsp))]
    {
        let _ = (columns, depth, weights, pairs, px0, px1);
        false
    }
}

/// Whether [`with_vector_extensions`] may hand a [`Kernel`] a back end that
/// computes several of the head's cells at a time ([`Mac::head_cells`]):
/// on x86-64 hosts with `std`. Elsewhere (the Cortex-M7) the head builds no
/// [`crate::ops::cdf_head::Lanes`], whose copy of the prior offsets only a
/// vector back end reads.
pub const HEAD_LANES: bool = cfg!(all(not(eomap_dsp), feature = "std", target_arch = "x86_64"));

/// Whether [`with_vector_extensions`] may hand a [`Kernel`] a back end with
/// the wide tile ([`Mac::WIDE`]): on x86-64 hosts with `std`, as for
/// [`HEAD_LANES`]. Elsewhere the convolution keeps no padded row band
/// (`conv::BAND_VALUES` is 0), which only the wide tile reads.
pub const WIDE_TILES: bool = HEAD_LANES;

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

    /// As [`dot_2x2_rows`]: by default [`Mac::dot_2x2`] of the two rows.
    #[inline(always)]
    fn dot_2x2_rows(columns: &Columns, depth: usize, rows: &[u8]) -> [i32; 4] {
        let (w0, w1) = rows.split_at(rows.len().min(2 * depth));
        Self::dot_2x2(columns, depth, w0, w1)
    }

    /// The int8 addition from its two inputs' tables, element by element
    /// ([`Tabulated::one`]); AVX2 does eight at a time.
    #[inline(always)]
    fn add_tabulated(t: &Tabulated, a: &[i16], b: &[i16], out: &mut [i16]) {
        for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
            *o = t.one(x, y);
        }
    }

    /// A [`dot_2x2`] tile's sums `[w0·x0, w0·x1, w1·x0, w1·x1]` plus bias,
    /// requantized: `[pixel][channel]`. By default [`Pair::requantize`] (the
    /// scalar definition); on the Cortex-M7 in assembly, both pixels of a
    /// channel at a time (19 instructions an output, against 35 compiled;
    /// 9.5 for a pair [within half range](Pair::within_half_range)).
    #[inline(always)]
    fn requantize_pair(pair: &Pair, sums: [i32; 4]) -> [[i16; 2]; 2] {
        pair.requantize(sums)
    }

    /// Whether the target has a wide tile ([`Mac::tile_wide`]): where not,
    /// the convolution compiles without it.
    const WIDE: bool = false;

    /// What [`Mac::plan_wide`] lays out once per convolution for
    /// [`Mac::tile_wide`]: [`NoPlan`] where the target has no wide tile.
    type Plan: Plan;

    /// Lays out a convolution's weights (a row of `depth` little-endian
    /// `i16`s per channel) and its channels' requantization for
    /// [`Mac::tile_wide`]. False, the plan unused, where the target has no
    /// wide tile or does not take this convolution (then the caller takes
    /// quads and pairs). By default false.
    #[inline(always)]
    fn plan_wide(plan: &mut Self::Plan, weights: &[u8], depth: usize, channels: &[Channel], output: Output) -> bool {
        let _ = (plan, weights, depth, channels, output);
        false
    }

    /// Every output channel of both pixels of `columns`, requantized, from
    /// a plan [`Mac::plan_wide`] accepted: pixel 0's into `px0`, pixel 1's
    /// into `px1`. By default nothing (no plan is ever accepted).
    #[inline(always)]
    fn tile_wide(columns: &Columns, plan: &Self::Plan, px0: &mut [i16], px1: &mut [i16]) {
        let _ = (columns, plan, px0, px1);
    }

    /// [`Mac::tile_wide`] for `pairs` adjacent pixel pairs of a row, with
    /// the columns read straight from the inputs: `windows` are the first
    /// pair's (an interior pair's, in reduction order), each next pair's
    /// start `2 · pixel_step` further on. The `2 · pairs` pixels' outputs
    /// go to `out`, channels-last. False, nothing written, where the target
    /// does not read these windows (then the caller gathers); by default false.
    #[inline(always)]
    fn tile_wide_windows(windows: &Windows<'_>, pairs: usize, plan: &Self::Plan, out: &mut [i16]) -> bool {
        let _ = (windows, pairs, plan, out);
        false
    }

    /// The distributional head's decision for the first cells of `out`
    /// several at a time, each exactly as the scalar loop of
    /// [`crate::ops::cdf_head`] decides it (0 where `decided` says no):
    /// how many cells it did, a multiple of its lanes. By default none
    /// (0): the scalar loop does every cell.
    #[inline(always)]
    fn head_cells(
        lanes: &crate::ops::cdf_head::Lanes<'_>,
        input: &[i16],
        prior: &[i8],
        out: &mut [fixed::types::U5F3],
        decided: &impl Fn(usize) -> bool,
    ) -> usize {
        let _ = (lanes, input, prior, out, decided);
        0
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

/// One output channel of a convolution: its bias (the input zero point
/// folded in) and its requantization.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Channel {
    /// Bias, less `input zero point · Σ weights`.
    pub bias: i32,
    /// From the accumulator to the output's scale.
    pub requantizer: Requantizer,
}

/// A convolution's output: its zero point and clamp.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Output {
    /// Zero point.
    pub zero_point: i32,
    /// Lower clamp (the zero point after a ReLU, else the activations' lowest value).
    pub min: i32,
    /// Upper clamp (the activations' highest value).
    pub max: i32,
}

/// A [`Mac::Plan`]: made empty once per convolution, filled by [`Mac::plan_wide`].
pub trait Plan {
    /// An empty plan.
    fn new() -> Self;
}

/// The plan of a target without a wide tile: nothing.
pub struct NoPlan;
impl Plan for NoPlan {
    #[inline(always)]
    fn new() -> Self {
        NoPlan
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

/// Two output channels' bias and requantization, with the output's zero
/// point and clamp: what [`Mac::requantize_pair`] needs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Pair {
    /// Biases.
    pub bias: [i32; 2],
    /// Requantizers.
    pub requantizers: [Requantizer; 2],
    /// Zero point of the output.
    pub zero_point: i32,
    /// Lower clamp (the zero point after a ReLU, else the activations' lowest value).
    pub min: i32,
    /// Upper clamp (the activations' highest value).
    pub max: i32,
    /// See [`Pair::shifts_right_only`].
    right_only: bool,
    /// See [`Pair::within_half_range`].
    half_range: bool,
    /// The shorter path's constants, decoded once: each channel's doubled
    /// bias and rounding half `2^(r−1)`, and the clamp's ends as packed halves.
    doubled_bias: [i32; 2],
    halves: [i32; 2],
    clamp_words: [u32; 2],
}

impl Pair {
    /// The pair of two channels' biases and requantizers.
    pub fn new(bias: [i32; 2], requantizers: [Requantizer; 2], zero_point: i32, [min, max]: [i32; 2]) -> Self {
        let right_only = requantizers.iter().all(|r| {
            let (multiplier, left, _, _) = r.parts();
            left == 0 && multiplier != i32::MIN
        });
        Self {
            bias,
            requantizers,
            zero_point,
            min,
            max,
            right_only,
            half_range: false,
            doubled_bias: [0; 2],
            halves: [0; 2],
            clamp_words: [0; 2],
        }
    }

    /// The same pair, with the caller's promise that every `bias + sum` it
    /// will requantize (wrapping, as [`Pair::requantize`] adds) lies in
    /// `[-2^30, 2^30)`: a convolution whose every channel's accumulation
    /// bound is below `2^30` ([`crate::quant::accumulation_bound`]) can make
    /// it. Then the high multiply can run on the doubled sum (`SMMULR`) and
    /// the rounding shift needs no remainder test: the Cortex-M7's shorter
    /// path ([`Pair::within_half_range`]). A broken promise gives wrong
    /// outputs, never undefined behaviour: the assembly touches registers only.
    pub fn with_sums_below_half_range(mut self) -> Self {
        let shifts = self.requantizers.iter().all(|r| {
            let (_, _, right, _) = r.parts();
            (1..=31).contains(&right)
        });
        self.half_range = self.right_only && shifts && self.min >= i16::MIN as i32 && self.max <= i16::MAX as i32;
        self.doubled_bias = self.bias.map(|b| b.wrapping_shl(1));
        self.halves = self.requantizers.map(|r| {
            let (_, _, right, _) = r.parts();
            1i32.wrapping_shl(right.wrapping_sub(1))
        });
        let packed = |v: i32| pack_pair(v as i16, v as i16);
        self.clamp_words = [packed(self.min), packed(self.max)];
        self
    }

    /// Each channel's doubled bias (wrapping) and rounding half `2^(r−1)`,
    /// and the clamp's `[min, max]` as packed halves: the constants of the
    /// Cortex-M7's shorter path (meaningful [within half
    /// range](Pair::within_half_range)).
    pub fn half_range_constants(&self) -> ([i32; 2], [i32; 2], [u32; 2]) {
        (self.doubled_bias, self.halves, self.clamp_words)
    }

    /// Whether the Cortex-M7's shortest path applies: the caller promised
    /// sums within `[-2^30, 2^30)` ([`Pair::with_sums_below_half_range`]),
    /// both requantizers shift right only, by 1 to 31, and neither multiplier
    /// is `i32::MIN`; and the clamp lies within `i16` (it runs on packed halves).
    pub fn within_half_range(&self) -> bool {
        self.half_range
    }

    /// `sums` (as [`dot_2x2`] returns them) plus bias, requantized: the scalar definition.
    #[inline(always)]
    pub fn requantize(&self, [s00, s01, s10, s11]: [i32; 4]) -> [[i16; 2]; 2] {
        let one = |c: usize, sum: i32| {
            self.requantizers[c].to_activation(self.bias[c].wrapping_add(sum), self.zero_point, self.min, self.max)
        };
        [[one(0, s00), one(1, s10)], [one(0, s01), one(1, s11)]]
    }

    /// Whether both requantizers shift right only and neither multiplier is
    /// `i32::MIN` (all a valid blob has): then the high multiply cannot
    /// saturate and needs no test, the case the Cortex-M7's assembly takes.
    pub fn shifts_right_only(&self) -> bool {
        self.right_only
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
    type Plan = NoPlan;

    #[inline(always)]
    fn dot_2x2(columns: &Columns, depth: usize, w0: &[u8], w1: &[u8]) -> [i32; 4] {
        dot_2x2(columns, depth, w0, w1)
    }

    #[inline(always)]
    fn dot_2x2_rows(columns: &Columns, depth: usize, rows: &[u8]) -> [i32; 4] {
        dot_2x2_rows(columns, depth, rows)
    }

    #[inline(always)]
    fn requantize_pair(pair: &Pair, sums: [i32; 4]) -> [[i16; 2]; 2] {
        #[cfg(eomap_dsp)]
        {
            if pair.within_half_range() {
                return dsp::requantize_pair_half_range(pair, sums);
            }
            if pair.shifts_right_only() {
                return dsp::requantize_pair(pair, sums);
            }
        }
        pair.requantize(sums)
    }
}

/// Self-check of [`Mac::requantize_pair`] on this target (run by the
/// firmware under QEMU, where the Cortex-M7's assembly is live, and by the
/// tests): against [`Pair::requantize`], the scalar definition, over
/// pseudo-random sums (their extremes too; half the cases within the half
/// range [`Pair::with_sums_below_half_range`] promises, its ends included), biases, multipliers across
/// `[2^30, 2^31)` and zero, right shifts 0 to 31, zero points and clamps of
/// every activation width with and without a ReLU; and [`dot8_words`]
/// (the head's bins) against [`dot8_words_portable`] on words with the
/// halves' extremes, and [`sum_halves`] against [`sum_halves_portable`]
/// on the same bytes. Returns the number of cases checked, or 0 at the
/// first difference.
#[inline(never)]
pub fn check_requantize() -> usize {
    let mut state = 0x9e37_79b9u32;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        state
    };
    let mut checked = 0;
    for case in 0..2048u32 {
        let bits = 8 + case % 9;
        let (low, high) = (-(1i32 << (bits - 1)), (1i32 << (bits - 1)) - 1);
        let zero_point = (next() % (1 << bits)) as i32 + low;
        let min = if case % 2 == 0 { zero_point } else { low };
        let requantizer = |r: u32| {
            let multiplier = match r % 8 {
                0 => 0,
                1 => i32::MAX,
                _ => (1 << 30) | (r >> 2) as i32,
            };
            Requantizer::new(multiplier, -(((r >> 3) % 32) as i32))
        };
        let bias = [next() as i32 >> (next() % 32), next() as i32 >> 8];
        let pair = Pair::new(
            bias,
            [requantizer(next()), requantizer(next())],
            zero_point,
            [min, high],
        );
        // Every other case promises sums within half range (bias + sum in
        // `[-2^30, 2^30)`, its ends among them), the Cortex-M7's shortest path.
        let half_range = case % 4 < 2;
        let pair = if half_range {
            pair.with_sums_below_half_range()
        } else {
            pair
        };
        let any_sum = |r: u32| match r % 16 {
            0 => i32::MIN,
            1 => i32::MAX,
            _ => (r as i32) >> (r % 24),
        };
        let sum = |r: u32, c: usize| {
            if half_range {
                let x = match r % 8 {
                    0 => -(1 << 30),
                    1 => (1 << 30) - 1,
                    _ => (r as i32) >> (2 + r % 24),
                };
                x.wrapping_sub(bias[c])
            } else {
                any_sum(r)
            }
        };
        let sums = [sum(next(), 0), sum(next(), 0), sum(next(), 1), sum(next(), 1)];
        if Baseline::requantize_pair(&pair, sums) != pair.requantize(sums) {
            return 0;
        }
        // The head's bin: the target's four words against their definition,
        // the halves' extremes (-32768 · -32768 twice wraps) among them.
        let word = |r: u32, s: u32| match r % 8 {
            0 => 0x8000_8000,
            1 => 0x7fff_7fff,
            _ => s,
        };
        let mut words = [0u32; 8];
        for v in words.iter_mut() {
            *v = word(next(), next());
        }
        let (x, w) = (
            [words[0], words[1], words[2], words[3]],
            [words[4], words[5], words[6], words[7]],
        );
        let acc = any_sum(next());
        if dot8_words(&x, &w, acc) != dot8_words_portable(&x, &w, acc) {
            return 0;
        }
        // A weight row's sum: the same words as bytes, from an offset of 0
        // to 3 (unaligned loads) and of every length up to 32 bytes.
        let bytes: [u8; 32] = core::array::from_fn(|i| (words[i / 4] >> (8 * (i % 4))) as u8);
        let (from, len) = ((case % 4) as usize, (case / 4 % 29) as usize);
        let row = bytes.get(from..from + len).unwrap_or(&[]);
        if sum_halves(row) != sum_halves_portable(row) {
            return 0;
        }
        checked += 1;
    }
    checked
}

/// The cases [`check_pair_loops`] runs: four for each input shape
/// [`reads_windows`] may name and four for each depth of the spec's
/// gathered convolutions.
pub const PAIR_LOOP_CASES: usize = 4 * 5 + 4 * 5;

/// The channel pairs' loops ([`pairs_of_window`], [`pairs_of_columns`])
/// against their definition, tile by tile ([`dot_2x2_window_portable`] or
/// [`dot_2x2_portable`], then [`Pair::requantize`]), on pseudo-random
/// inputs, weights and pairs within half range (one to three pairs a
/// case): run by the firmware at start-up, where the Cortex-M7's loops are
/// live. Returns how many of the [`PAIR_LOOP_CASES`] the target took (all
/// of them on the Cortex-M7, none elsewhere), or `None` at the first
/// difference or at a loop that wrote without taking the case.
#[inline(never)]
pub fn check_pair_loops() -> Option<usize> {
    #[repr(C, align(4))]
    struct Aligned<T>(T);
    const PAIRS: usize = 3;
    const ROWS: usize = 4 * 432;
    let mut state = 0x6a09_e667u32;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        state
    };
    let mut input = Aligned([0i16; (2 * 16 + 4) * 32]);
    let mut weights = Aligned([0u8; PAIRS * ROWS]);
    let mut columns = Columns::new();
    let mut taken = 0;
    let shapes = [(8, 64), (8, 32), (16, 32), (16, 16), (32, 16)];
    let depths = [72, 144, 216, 288, 432];
    for case in 0..PAIR_LOOP_CASES {
        let count = 1 + case % PAIRS;
        let (window, depth) = match (shapes.get(case / 4), depths.get((case / 4).wrapping_sub(shapes.len()))) {
            (Some(&(c, n)), _) => (Some((c, n)), 9 * c),
            (None, Some(&depth)) => (None, depth),
            (None, None) => return None,
        };
        // Activations of 13 bits, int8 weights (as the blob widens them to
        // little-endian `i16`s): every sum of the spec's depths is within
        // `2^28` (`432 · 2^12 · 2^7`), every bias too, so `bias + sum` is
        // within the half range the pairs promise.
        input.0.iter_mut().for_each(|v| *v = next() as i16 >> 3);
        for w in weights.0.chunks_exact_mut(2) {
            w.copy_from_slice(&(next() as i8 as i16).to_le_bytes());
        }
        for pixel in 0..2 {
            for k in 0..depth {
                columns.put(pixel, k, next() as i16 >> 3);
            }
        }
        let requantizer = |r: u32| Requantizer::new((1 << 30) | (r >> 2) as i32, -(1 + (r % 31) as i32));
        let mut pairs = [Pair::default(); PAIRS];
        for pair in pairs.iter_mut() {
            let zero_point = next() as i16 as i32;
            let min = if next() % 2 == 0 { zero_point } else { i16::MIN as i32 };
            let bias = [next() as i32 >> 4, next() as i32 >> 4];
            *pair = Pair::new(
                bias,
                [requantizer(next()), requantizer(next())],
                zero_point,
                [min, i16::MAX as i32],
            )
            .with_sums_below_half_range();
        }
        let pairs = pairs.get(..count).unwrap_or(&[]);
        let (Some(half_range), Some(rows)) = (HalfRangePairs::new(pairs), weights.0.get(..count * 4 * depth)) else {
            return None;
        };
        let mut got = [[0i16; 2 * PAIRS]; 2];
        let [px0, px1] = &mut got;
        let took = match window {
            Some((c, n)) => {
                let src = input.0.get(..(2 * n + 4) * c).unwrap_or(&[]);
                pairs_of_window(src, c, n, rows, half_range, px0, px1)
            }
            None => pairs_of_columns(&columns, depth, rows, half_range, px0, px1),
        };
        let mut want = [[0i16; 2 * PAIRS]; 2];
        for (co, (pair, two)) in pairs.iter().zip(rows.chunks_exact((4 * depth).max(1))).enumerate() {
            let sums = match window {
                Some((c, n)) => dot_2x2_window_portable(input.0.get(..(2 * n + 4) * c).unwrap_or(&[]), c, n, two),
                None => {
                    let (w0, w1) = two.split_at(two.len().min(2 * depth));
                    dot_2x2_portable(&columns, depth, w0, w1)
                }
            };
            let [r0, r1] = pair.requantize(sums);
            for (pixel, r) in want.iter_mut().zip([r0, r1]) {
                if let Some(out) = pixel.get_mut(2 * co..2 * co + 2) {
                    out.copy_from_slice(&r);
                }
            }
        }
        match (took, got == want) {
            (true, true) => taken += 1,
            (false, _) if got == [[0; 2 * PAIRS]; 2] => {}
            _ => return None,
        }
    }
    Some(taken)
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
/// 16 int16 lanes), with AVX-512 VNNI (on 256-bit vectors, whose `vpdpwssd`
/// takes its broadcast operand from memory) or else AVX-VNNI too where it
/// has that, else the baseline. All compute the same integer sums, so the
/// results are the same bit for bit.
#[inline(always)]
pub fn with_vector_extensions<K: Kernel>(kernel: K) -> K::Output {
    #[cfg(all(not(eomap_dsp), feature = "std", target_arch = "x86_64"))]
    {
        if avx2::has_avx512_vnni() {
            // SAFETY: the CPU has AVX2 and these AVX-512 parts (checked just
            // above), the one requirement of calling a function compiled with them.
            return unsafe { avx2::run_avx512_vnni(kernel) };
        }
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
mod avx2;

mod portable;
#[cfg(not(eomap_dsp))]
use portable::dot_2x2_vectorizable;
pub use portable::{dot_2x2_portable, dot_2x2_window_portable};

#[cfg(eomap_dsp)]
mod dsp;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::quant::reference;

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

    /// The wide tile of every back end this host can run (AVX2, AVX2 with
    /// AVX-VNNI, AVX-512 VNNI), at the spec's shapes and a few others, with
    /// random weights, biases and requantizers, against the portable sums
    /// requantized by the scalar definition; and the convolutions it must
    /// refuse (channels not in eights, an odd depth, a left shift).
    #[test]
    fn every_host_wide_tile_equals_the_portable_path() {
        const MAX_OUTS: usize = 32;
        struct WideTile<'a>(&'a Columns, usize, &'a [u8], &'a [Channel], Output);
        impl Kernel for WideTile<'_> {
            type Output = Option<[[i16; MAX_OUTS]; 2]>;
            fn run<M: Mac>(self) -> Self::Output {
                let WideTile(columns, depth, weights, channels, output) = self;
                let mut plan = M::Plan::new();
                if !M::plan_wide(&mut plan, weights, depth, channels, output) {
                    return None;
                }
                let [mut px0, mut px1] = [[i16::MIN; MAX_OUTS]; 2];
                M::tile_wide(columns, &plan, &mut px0, &mut px1);
                Some([px0, px1])
            }
        }
        /// The same through [`Mac::tile_wide_windows`], two pixel pairs: the
        /// columns laid out in `src` as `rows` runs, each run of pixels 0, 1, 1, 0.
        struct WideWindows<'a>(&'a [(&'a [i16], Window)], &'a [u8], usize, &'a [Channel], Output);
        impl Kernel for WideWindows<'_> {
            type Output = Option<[[i16; MAX_OUTS]; 4]>;
            fn run<M: Mac>(self) -> Self::Output {
                let WideWindows(sources, weights, depth, channels, output) = self;
                let mut plan = M::Plan::new();
                let mut windows = Windows::default();
                if !M::plan_wide(&mut plan, weights, depth, channels, output)
                    || !sources.iter().all(|&(src, window)| windows.push(src, window))
                {
                    return None;
                }
                let mut out = [i16::MIN; 4 * MAX_OUTS];
                let outs = channels.len();
                if !M::tile_wide_windows(&windows, 2, &plan, &mut out[..4 * outs]) {
                    return None;
                }
                let mut px = [[i16::MIN; MAX_OUTS]; 4];
                for (q, p) in px.iter_mut().enumerate() {
                    p[..outs].copy_from_slice(&out[q * outs..(q + 1) * outs]);
                }
                Some(px)
            }
        }
        let mut state = 0x2545_f491u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state
        };
        let mut ran = 0;
        let shapes = [
            (8, 72),
            (8, 216),
            (16, 144),
            (16, 432),
            (32, 288),
            (32, 72),
            (8, 2),
            (24, 30),
            (16, 6),
        ];
        let refused = [(4, 72), (12, 72), (8, 71)];
        for (case, &(outs, depth)) in shapes.iter().chain(&refused).enumerate() {
            let (columns, _, _) = fill(case as u32 * 11 + 5, depth);
            let mut weights = [0u8; MAX_OUTS * 2 * MAX_DEPTH];
            weights.iter_mut().for_each(|w| *w = next() as u8);
            let weights = &weights[..outs * 2 * depth];
            let mut channels = [Channel::default(); MAX_OUTS];
            for c in channels.iter_mut() {
                *c = Channel {
                    bias: next() as i32 >> 8,
                    requantizer: Requantizer::new((1 << 30) | (next() >> 2) as i32, -((next() % 24) as i32) - 4),
                };
            }
            let left_shift = case == 2;
            if left_shift {
                channels[3].requantizer = Requantizer::new(1 << 30, 2);
            }
            let channels = &channels[..outs];
            let zero_point = (next() % 200) as i32 - 100;
            let output = Output {
                zero_point,
                min: if case % 2 == 0 { zero_point } else { -2048 },
                max: if case % 3 == 0 { 127 } else { 2047 },
            };
            let mut expected = [[0i16; MAX_OUTS]; 2];
            for (co, ch) in channels.iter().enumerate() {
                let row = &weights[co * 2 * depth..(co + 1) * 2 * depth];
                let [s0, s1, ..] = dot_2x2_portable(&columns, depth, row, row);
                for (px, sum) in expected.iter_mut().zip([s0, s1]) {
                    px[co] = ch.requantizer.to_activation(
                        ch.bias.wrapping_add(sum),
                        output.zero_point,
                        output.min,
                        output.max,
                    );
                }
            }
            let takes = outs % 8 == 0 && depth % 2 == 0 && !left_shift;
            let check = |got: Option<[[i16; MAX_OUTS]; 2]>, what: &str| match got {
                Some([px0, px1]) => {
                    assert!(takes, "{what}: took {outs} channels, depth {depth}");
                    assert_eq!(px0[..outs], expected[0][..outs], "{what}: pixel 0, {outs} x {depth}");
                    assert_eq!(px1[..outs], expected[1][..outs], "{what}: pixel 1, {outs} x {depth}");
                    assert!(px0[outs..].iter().chain(&px1[outs..]).all(|&v| v == i16::MIN));
                }
                None => assert!(
                    !takes || what.starts_with("baseline"),
                    "{what}: refused {outs} x {depth}"
                ),
            };
            // The columns as windows: three runs where the depth splits so, else one.
            let rows = if depth % 6 == 0 { 3 } else { 1 };
            let run = depth / rows;
            let mut src = [0i16; 4 * MAX_DEPTH];
            for (k, v) in src.iter_mut().enumerate().take(4 * depth) {
                let (r, rest) = (k / (4 * run), k % (4 * run));
                let pixel = [0, 1, 1, 0][rest / run];
                *v = columns.get(pixel, r * run + rest % run) as i16;
            }
            let window = Window {
                start: 0,
                row_stride: 4 * run,
                rows,
                tap_stride: 0,
                taps: 1,
                run,
                k_stride: run,
                k_offset: 0,
                pixel_step: run,
            };
            let src = &src[..4 * depth];
            // And as two inputs of two values a tap each (a concatenation of
            // two 2-channel inputs): every run a single reduction pair, its
            // partner in the other window.
            let (mut first, mut second) = ([0i16; 2 * MAX_DEPTH], [0i16; 2 * MAX_DEPTH]);
            for (k, v) in first.iter_mut().zip(second.iter_mut()).enumerate().take(2 * depth) {
                let (tap, pixel, i) = (k / 8, [0, 1, 1, 0][k % 8 / 2], k % 2);
                *v.0 = columns.get(pixel, 4 * tap + i) as i16;
                *v.1 = columns.get(pixel, 4 * tap + 2 + i) as i16;
            }
            let tap = |k_offset| Window {
                start: 0,
                row_stride: 0,
                rows: 1,
                tap_stride: 8,
                taps: depth / 4,
                run: 2,
                k_stride: 4,
                k_offset,
                pixel_step: 2,
            };
            let two_inputs = [(&first[..2 * depth], tap(0)), (&second[..2 * depth], tap(2))];
            let sources: &[(&[i16], Window)] = if depth % 4 == 0 { &two_inputs } else { &[] };
            let one_input = [(src, window)];
            // Four pixels, 0, 1, 1, 0: the second pair's outputs are the first's swapped.
            let check_windows = |got: Option<[[i16; MAX_OUTS]; 4]>, what: &str| {
                check(got.map(|[a, b, ..]| [a, b]), what);
                check(got.map(|[.., c, d]| [d, c]), what);
            };
            check(
                WideTile(&columns, depth, weights, channels, output).run::<Baseline>(),
                "baseline",
            );
            for sources in [&one_input[..], sources].into_iter().filter(|s| !s.is_empty()) {
                check_windows(
                    WideWindows(sources, weights, depth, channels, output).run::<Baseline>(),
                    "baseline, windows",
                );
            }
            #[cfg(all(not(eomap_dsp), feature = "std", target_arch = "x86_64"))]
            for (layout, sources) in [&one_input[..], sources]
                .into_iter()
                .filter(|s| !s.is_empty())
                .enumerate()
            {
                // The columns' tile once, the windows in each layout.
                let check = |got, what| {
                    if layout == 0 {
                        check(got, what)
                    }
                };
                let tile = || WideTile(&columns, depth, weights, channels, output);
                let windows = || WideWindows(sources, weights, depth, channels, output);
                if std::is_x86_feature_detected!("avx2") {
                    // SAFETY: AVX2 is present (checked).
                    check(unsafe { avx2::run(tile()) }, "avx2");
                    // SAFETY: as above.
                    check_windows(unsafe { avx2::run(windows()) }, "avx2, windows");
                    ran += 2;
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("avxvnni") {
                    // SAFETY: AVX2 and AVX-VNNI are present (checked).
                    check(unsafe { avx2::run_vnni(tile()) }, "avx-vnni");
                    // SAFETY: as above.
                    check_windows(unsafe { avx2::run_vnni(windows()) }, "avx-vnni, windows");
                    ran += 2;
                }
                if avx2::has_avx512_vnni() {
                    // SAFETY: AVX2 and the AVX-512 parts are present (checked).
                    check(unsafe { avx2::run_avx512_vnni(tile()) }, "avx512-vnni");
                    // SAFETY: as above.
                    check_windows(unsafe { avx2::run_avx512_vnni(windows()) }, "avx512-vnni, windows");
                    ran += 2;
                }
            }
        }
        #[cfg(feature = "std")]
        std::println!("wide tiles checked: {ran}");
        let _ = ran;
    }

    /// The head's interpolation on eight lanes (`avx2::interpolated_lanes`)
    /// against its scalar definition at every fine index of small tables,
    /// and past both ends (clamped), the entries' extremes among them.
    #[cfg(all(not(eomap_dsp), feature = "std", target_arch = "x86_64"))]
    #[test]
    fn interpolated_lanes_equal_the_scalar_definition() {
        use core::arch::x86_64::*;
        if !std::is_x86_feature_detected!("avx2") {
            return;
        }
        let mut state = 0x1234_5678u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state
        };
        for round in 0..40 {
            let len = 2usize << (round % 5);
            let most = (1u32 << 24) - 1;
            let mut entries: std::vec::Vec<u32> = (0..len)
                .map(|i| match (round % 3, i) {
                    // The largest steps a table can hold, at the top end too.
                    (0, i) if i >= len / 2 => most,
                    (0, _) => 0,
                    _ => next() % (most + 1),
                })
                .collect();
            entries.sort_unstable();
            let table: std::vec::Vec<u8> = entries.iter().flat_map(|e| e.to_le_bytes()).collect();
            let last = len as i32 - 1;
            let scalar = |fine: i32| {
                let f = fine.clamp(0, last << 8);
                let (i, w) = ((f >> 8) as usize, f as u32 & 0xff);
                let (e, n) = (entries[i], entries.get(i + 1).copied().unwrap_or(0));
                e.wrapping_add(n.wrapping_sub(e).wrapping_mul(w).wrapping_add(128) >> 8) as i32
            };
            for start in (-600..(last << 8) + 600).step_by(8) {
                let fines: [i32; 8] = core::array::from_fn(|i| start + i as i32);
                let mut got = [0i32; 8];
                // SAFETY: the CPU has AVX2 (checked above); `got` holds the 8 lanes.
                unsafe {
                    let v = avx2::interpolated_lanes(&table, _mm256_loadu_si256(fines.as_ptr().cast()));
                    _mm256_storeu_si256(got.as_mut_ptr().cast(), v);
                }
                assert_eq!(got, fines.map(scalar), "round {round}, from {start}");
            }
        }
    }

    #[test]
    fn the_pair_loops_check_runs_clean_and_the_host_takes_none() {
        // The Cortex-M7 takes every case (its firmware checks that at
        // start-up); the host has no such loops and must write nothing.
        assert_eq!(check_pair_loops(), Some(0));
    }

    #[test]
    fn copied_runs_equal_the_portable_path() {
        let src: [i16; 16] = [-2048, -1, 0, 1, 2047, 5, -7, 9, 33, -90, 64, -64, 2, 3, 4, 5];
        // 28 halves: the last group has only its own 4.
        let (mut fast, mut slow) = ([7i16; 28], [7i16; 28]);
        copy_run(&mut fast, &src);
        portable::copy_run_portable(&mut slow, &src);
        assert_eq!(fast, slow);
        assert_eq!(&slow[..8], &[-2048, -1, 0, 1, 7, 7, 7, 7]);
        assert_eq!(slow[24..], [2, 3, 4, 5]);
    }

    #[test]
    fn requantized_pairs_equal_the_scalar_definition() {
        assert_eq!(check_requantize(), 2048);
        // The scalar definition is the exact one.
        let pair = Pair::new(
            [5, -7],
            [Requantizer::new(1 << 30, -3), Requantizer::new(i32::MAX, 0)],
            -3,
            [-2048, 2047],
        );
        let sums = [1000, -1000, 77, i32::MIN];
        let exact = |c: usize, s: i32| {
            let (m, shift) = [((1 << 30), -3), (i32::MAX, 0)][c];
            let r = reference::multiply_by_quantized_multiplier([5i32, -7][c].wrapping_add(s), m, shift) as i64 - 3;
            r.clamp(-2048, 2047) as i16
        };
        assert_eq!(
            pair.requantize(sums),
            [[exact(0, 1000), exact(1, 77)], [exact(0, -1000), exact(1, i32::MIN)]]
        );
    }

    #[test]
    fn a_window_read_in_place_equals_its_gathered_columns() {
        for (c, n) in [(8, 64), (8, 32), (16, 32), (16, 16), (32, 16), (4, 5)] {
            let depth = 9 * c;
            let input: std::vec::Vec<i16> = (0..n * n * c).map(|i| ((i * 7919) % 8191) as i16 - 4095).collect();
            let rows: std::vec::Vec<u8> = (0..4 * depth).map(|i| (i * 31 + 7) as u8).collect();
            let (y, x) = (n / 2, n / 2 - 1);
            let mut columns = Columns::new();
            for pixel in 0..2 {
                for ky in 0..3 {
                    for kx in 0..3 {
                        for ci in 0..c {
                            let at = ((y - 1 + ky) * n + x - 1 + kx + pixel) * c + ci;
                            columns.put(pixel, (ky * 3 + kx) * c + ci, input[at]);
                        }
                    }
                }
            }
            let (w0, w1) = rows.split_at(2 * depth);
            let src = &input[((y - 1) * n + x - 1) * c..];
            let gathered = dot_2x2_portable(&columns, depth, w0, w1);
            assert_eq!(dot_2x2_window_portable(src, c, n, &rows), gathered, "{c}x{n}");
            assert_eq!(dot_2x2_window(src, c, n, &rows), gathered, "{c}x{n}");
        }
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
