//! 2-D convolution, stride 1, "same" padding with the input zero point,
//! optional dilation and ReLU, per-output-channel requantization.
//!
//! Activations are channels-last (`[H][W][C]`, see [`super::Layout`]); the
//! first layer reads the caller's channels-first raster. Weights are
//! `[out][ky][kx][in]` (TFLite's OHWI), so one output channel's reduction
//! runs tap by tap over contiguous input channels; each int8 value is stored
//! as a little-endian `i16`, the operand width of the multiply-accumulate
//! instructions, so the inner loops load them and never unpack them.
//!
//! Two input tensors are read as their concatenation along channels, which
//! is how the decoder's skip connections are joined without a copy: both must
//! share one scale and zero point (the quantizer sees to it), exactly as
//! TFLite Micro requires of an int8 concatenation. An input can also be read
//! through a nearest-neighbour 2x upsampling ([`Conv::upsampled`]): it holds
//! half the side, and output cell `(y, x)` reads its pixel `(y / 2, x / 2)`,
//! which is how the decoder's upsamplings run without a tensor four times
//! their input's size (TFLite Micro would materialize the resize).

use super::mac::{self, Channel, Columns, Pair, Plan, Quad, Window, MAX_DEPTH};
use super::{le_i32, ActivationBits, Layout};
use crate::error::Error;
use crate::geometry::GRID;
use crate::quant::{reference as exact, Requantizer};

/// Most output channels of any convolution of the spec (per-channel
/// parameters are decoded once per call into a table of this size).
pub const MAX_OUT_CHANNELS: usize = {
    let mut max = 0;
    let mut i = 0;
    while i < crate::arch::LAYER_COUNT {
        if crate::arch::LAYERS[i].out_channels > max {
            max = crate::arch::LAYERS[i].out_channels;
        }
        i += 1;
    }
    max
};

/// Values of the padded row band the wide tile reads a row's every pixel
/// pair from ([`Band`]): input rows `size + 2 · pad` pixels wide, every
/// input's channels side by side, `2 · kernel` of them for a convolution
/// without dilation (a ring, each row held twice), `kernel` for a dilated
/// one with one input read as it is; the most any spec convolution needs
/// (9,792 values, 19 KiB: `dec2a`). 0 where the target has no wide tile
/// ([`mac::WIDE_TILES`]), so that the Cortex-M7's stack holds none.
pub(crate) const BAND_VALUES: usize = if mac::WIDE_TILES {
    let mut most = 0;
    let mut i = 0;
    while i < crate::arch::LAYER_COUNT {
        let l = &crate::arch::LAYERS[i];
        let one_input = l.inputs[1] == crate::arch::NONE && !crate::arch::is_upsampling(l.inputs[0]);
        let rows = if l.dilation == 1 {
            2 * l.kernel
        } else if one_input {
            l.kernel
        } else {
            0
        };
        let values = rows * (l.size + 2 * (l.kernel / 2 * l.dilation)) * l.in_channels;
        if matches!(l.kind, crate::arch::LayerKind::Conv) && values > most {
            most = values;
        }
        i += 1;
    }
    most
} else {
    0
};

/// Kernel side up to which an upsampled input's kernel rows are kept
/// written out ([`UPSAMPLED_ROW_VALUES`]); wider kernels read it tap by tap.
const MAX_ROWS_KEPT: usize = 3;

/// Activations of the kernel rows of upsampled inputs [`conv2d`] keeps
/// written out on its stack (the model's convolutions keep them in their
/// scratch in the arena, [`crate::arch::kept_row_values`]): the most any spec convolution needs,
/// `kernel` rows of side `size` of each input it reads through an
/// upsampling (3,072 values, 6 KiB: `dec1a` and `dec2a` alike). Other shapes
/// whose rows do not fit read tap by tap.
pub const UPSAMPLED_ROW_VALUES: usize = {
    let mut most = 0;
    let mut i = 0;
    while i < crate::arch::LAYER_COUNT {
        let l = &crate::arch::LAYERS[i];
        let mut bytes = 0;
        let mut part = 0;
        while part < 2 {
            if crate::arch::is_upsampling(l.inputs[part]) {
                let up = &crate::arch::LAYERS[l.inputs[part] as usize];
                bytes += l.kernel * l.size * up.out_channels;
            }
            part += 1;
        }
        if bytes > most {
            most = bytes;
        }
        i += 1;
    }
    most
};

/// A convolution's shape and parameters. Weights are `[out][ky][kx][in]`, each a little-endian `i16`.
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
    /// Element order of the input(s); the output is always channels-last.
    pub input_layout: Layout,
    /// Zero point of the input(s): also the padding value.
    pub input_zero_point: i32,
    /// Zero point of the output.
    pub output_zero_point: i32,
    /// Clamp the output at the zero point (ReLU).
    pub relu: bool,
    /// The activations' width: inputs are expected in it (the zero point
    /// must be), the output is clamped to it.
    pub activations: ActivationBits,
    /// Which inputs are read through a nearest 2x upsampling: such an input
    /// holds `(size / 2)²` pixels (`size` even, channels-last), each standing
    /// for a 2x2 block, exactly as [`super::upsample::upsample_2x`] would
    /// write it out. An entry past the inputs is ignored.
    pub upsampled: [bool; 2],
    /// `out · k · k · in` weights, each a little-endian `i16` (int8 values
    /// for a blob's; any `i16` computes exactly).
    pub weights: &'a [u8],
    /// `out` little-endian `i32` biases at scale `in_scale · w_scale`.
    pub bias: &'a [u8],
    /// `out` little-endian `(multiplier, shift)` `i32` pairs.
    pub requant: &'a [u8],
}

impl Conv<'_> {
    /// Length of one output channel's reduction: `in_channels · k²`.
    pub const fn depth(&self) -> usize {
        self.in_channels * self.kernel * self.kernel
    }

    /// Pixels held by input `part`: `size²`, or `(size / 2)²` for an upsampled one.
    const fn cells_of(&self, part: usize) -> usize {
        let side = self.side_of(part);
        side * side
    }

    /// Side of input `part` in pixels.
    const fn side_of(&self, part: usize) -> usize {
        if part < 2 && self.upsampled[part] {
            self.size / 2
        } else {
            self.size
        }
    }

    /// The inputs as the gather reads them (past two, none).
    fn parts<'i>(&self, inputs: &[&'i [i16]]) -> ([Part<'i>; 2], usize) {
        let mut parts = [Part::default(); 2];
        for (i, (slot, data)) in parts.iter_mut().zip(inputs).enumerate() {
            let side = self.side_of(i);
            *slot = Part {
                data,
                channels: data.len() / (side * side).max(1),
                side,
                upsampled: self.upsampled[i],
            };
        }
        (parts, inputs.len().min(2))
    }

    fn check(&self, inputs: &[&[i16]], out_len: usize) -> Result<(), Error> {
        let cells = self.size * self.size;
        let input_channels: usize = inputs
            .iter()
            .enumerate()
            .map(|(i, part)| part.len() / self.cells_of(i).max(1))
            .sum();
        let any_upsampled = self.upsampled.iter().take(inputs.len()).any(|&u| u);
        let ok = self.size > 0
            && inputs.len() <= 2
            && (!any_upsampled || (self.size.is_multiple_of(2) && self.input_layout == Layout::ChannelsLast))
            && self.size <= GRID
            && self.kernel % 2 == 1
            && self.dilation > 0
            && self.in_channels > 0
            && self.out_channels > 0
            && self.depth() <= MAX_DEPTH
            && self.out_channels <= MAX_OUT_CHANNELS
            && self.input_zero_point.unsigned_abs() <= self.activations.magnitude()
            && inputs
                .iter()
                .enumerate()
                .all(|(i, part)| part.len().checked_rem(self.cells_of(i)) == Some(0))
            && input_channels == self.in_channels
            && out_len == self.out_channels * cells
            && self.weights.len() == 2 * self.out_channels * self.depth()
            && self.bias.len() == 4 * self.out_channels
            && self.requant.len() == 8 * self.out_channels;
        if ok {
            Ok(())
        } else {
            Err(Error::Shape)
        }
    }
}

/// The channels of a single input (0 for none).
#[inline(always)]
fn part_channels(part: Option<&Part<'_>>) -> usize {
    part.map_or(0, |part| part.channels)
}

/// One input as the gather reads it: channels-last pixels of `side²`, each
/// standing for one output cell, or for a 2x2 block if `upsampled`.
#[derive(Clone, Copy, Default)]
struct Part<'a> {
    data: &'a [i16],
    channels: usize,
    side: usize,
    upsampled: bool,
}

impl Part<'_> {
    /// The window of one tap for both pixels of a pair: pixel 0 reads what
    /// output cell `(iy, ix)` reads, pixel 1 what `(iy, ix + 1)` reads (the
    /// same input pixel or the next one), landing at reduction index `k`.
    #[inline(always)]
    fn pair_tap<const UP: bool>(&self, iy: usize, ix: usize, k: usize) -> Window {
        let start = self.at::<UP>(iy, ix);
        Window {
            start,
            row_stride: 0,
            rows: 1,
            tap_stride: 0,
            taps: 1,
            run: self.channels,
            k_stride: 0,
            k_offset: k,
            pixel_step: self.at::<UP>(iy, ix.wrapping_add(1)).wrapping_sub(start),
        }
    }

    /// Offset in `data` of the pixel output cell `(iy, ix)` reads (channels-last);
    /// wrapping arithmetic, so that an index computed for a tap in the padding
    /// is merely out of bounds.
    /// `UP`: whether any input of the call is upsampled (a constant, so that
    /// convolutions without one compile to the plain indexing).
    #[inline(always)]
    fn at<const UP: bool>(&self, iy: usize, ix: usize) -> usize {
        let (iy, ix) = if UP && self.upsampled {
            (iy / 2, ix / 2)
        } else {
            (iy, ix)
        };
        iy.wrapping_mul(self.side).wrapping_add(ix).wrapping_mul(self.channels)
    }
}

/// Fills the columns of output pixels `(y, x0)` and `(y, x1)` with the raw
/// input for every tap and input channel, the input zero point for taps in
/// the padding (the zero point is folded into the bias, see [`conv2d`]).
#[inline(always)]
fn gather<const UP: bool>(
    p: &Conv<'_>,
    parts: &[Part<'_>],
    kept: &KeptRows<'_>,
    y: usize,
    xs: [usize; 2],
    columns: &mut Columns,
) {
    let (n, k, d) = (p.size, p.kernel, p.dilation);
    let pad = k / 2 * d;
    // Raw inputs (the zero point is folded into the bias, see `conv2d_checked`),
    // so the padding is the zero point itself.
    let padding = p.input_zero_point as i16;
    let cells = n * n;
    let channels_last = p.input_layout == Layout::ChannelsLast;
    // The interior (every tap of both pixels inside): whole windows, no border
    // tests. Measured on the Cortex-M7: 93 M → 85 M instructions per
    // inference against per-pixel runs; on the host 0.67 → 0.62 s for 215 maps.
    let [x0, x1] = xs;
    let inside = y >= pad && y + pad < n && x0 >= pad && x1 + pad < n && x1 == x0 + 1;
    if channels_last && inside {
        let mut all = true;
        let mut k_offset = 0;
        for (i, part) in parts.iter().enumerate() {
            let c = part.channels;
            if UP && part.upsampled {
                all &= match kept.rows(i) {
                    // Kernel row `ky` written out at `ky · n · c` (`KeptRows`): a plain window.
                    Some(rows) => columns.put_window(rows, &tap_by_tap(p, (x0 - pad) * c, n * c, c, k_offset)),
                    None => upsampled_window::<UP>(p, part, y, x0, k_offset, columns),
                };
                k_offset += c;
                continue;
            }
            let start = part.at::<UP>(y - pad, x0 - pad);
            let window = if parts.len() == 1 && d == 1 {
                kernel_rows(p, start, n * c, c)
            } else {
                tap_by_tap(p, start, d * n * c, c, k_offset)
            };
            all &= columns.put_window(part.data, &window);
            k_offset += c;
        }
        if all {
            return;
        }
    }
    // A border pair: tap by tap, both pixels together where both are inside,
    // zeros (padding) where neither is.
    if channels_last && x1 == x0 + 1 && border_pair::<UP>(p, parts, y, x0, columns) {
        return;
    }
    for (pixel, &x) in xs.iter().enumerate() {
        for ky in 0..k {
            let iy = (y + ky * d).wrapping_sub(pad);
            let row_k = ky * k * p.in_channels;
            if iy >= n {
                columns.put_fill(pixel, row_k, k * p.in_channels, padding);
                continue;
            }
            // One input, dilation 1, the whole kernel row inside: the row's taps
            // are one contiguous run of pixels, so one copy.
            let first = x.wrapping_sub(pad);
            if let ([part], true, true) = (parts, channels_last && d == 1, first < n && x + pad < n) {
                if !(UP && part.upsampled) {
                    let at = part.at::<UP>(iy, first);
                    if let Some(src) = part.data.get(at..at + k * p.in_channels) {
                        columns.put_run(pixel, row_k, src);
                    }
                    continue;
                }
            }
            for kx in 0..k {
                let k0 = row_k + kx * p.in_channels;
                let ix = (x + kx * d).wrapping_sub(pad);
                if ix >= n {
                    columns.put_fill(pixel, k0, p.in_channels, padding);
                    continue;
                }
                let mut k = k0;
                for part in parts {
                    let channels = part.channels;
                    if channels_last {
                        let at = part.at::<UP>(iy, ix);
                        if let Some(src) = part.data.get(at..at + channels) {
                            columns.put_run(pixel, k, src);
                        }
                    } else {
                        let at = iy * n + ix;
                        let value = |c: usize| part.data.get(c * cells + at).copied().unwrap_or(0);
                        let whole = channels - channels % 4;
                        for c in (0..whole).step_by(4) {
                            columns.put4(pixel, k + c, [value(c), value(c + 1), value(c + 2), value(c + 3)]);
                        }
                        for c in whole..channels {
                            columns.put(pixel, k + c, value(c));
                        }
                    }
                    k += channels;
                }
            }
        }
    }
}

/// Whether output pixels `(y, x0)`, `(y, x1)` are an adjacent pair whose
/// every tap is inside the input (no padding).
#[inline(always)]
fn interior_pair(p: &Conv<'_>, y: usize, [x0, x1]: [usize; 2]) -> bool {
    let (n, pad) = (p.size, p.kernel / 2 * p.dilation);
    y >= pad && y + pad < n && x0 >= pad && x1 + pad < n && x1 == x0 + 1
}

/// The window of a non-upsampled input `part` (of `count`) of the interior
/// pixel pair `(y, x0)`, `(y, x0 + 1)` (see [`interior_pair`]),
/// channels-last, from reduction index `k_offset` on: what [`gather`]
/// copies for it. (`gather` builds its windows inline: called from there,
/// this function cost the Cortex-M7 37,000 instructions on `enc1a` alone.)
#[inline(always)]
fn plain_window<const UP: bool>(
    p: &Conv<'_>,
    count: usize,
    part: &Part<'_>,
    y: usize,
    x0: usize,
    k_offset: usize,
) -> Window {
    let (n, k, d) = (p.size, p.kernel, p.dilation);
    let (pad, c) = (k / 2 * d, part.channels);
    let start = part.at::<UP>(y - pad, x0 - pad);
    if count == 1 && d == 1 {
        kernel_rows(p, start, n * c, c)
    } else {
        tap_by_tap(p, start, d * n * c, c, k_offset)
    }
}

/// The window of an upsampled `c`-channel input of the interior pair at
/// `x0` in its kept rows (`KeptRows`: kernel row `ky` written out at
/// `ky · n · c`), from reduction index `k_offset` on.
#[inline(always)]
fn kept_window(p: &Conv<'_>, x0: usize, c: usize, k_offset: usize) -> Window {
    let pad = p.kernel / 2 * p.dilation;
    tap_by_tap(p, (x0 - pad) * c, p.size * c, c, k_offset)
}

/// The windows of every input of an interior pixel pair, channels-last
/// ([`plain_window`], [`kept_window`]); None if some input has none.
#[inline(always)]
fn interior_windows<'i, const UP: bool>(
    p: &Conv<'_>,
    parts: &[Part<'i>],
    kept: &'i KeptRows<'_>,
    y: usize,
    x0: usize,
) -> Option<mac::Windows<'i>> {
    let mut windows = mac::Windows::default();
    let mut k_offset = 0;
    for (i, part) in parts.iter().enumerate() {
        // An upsampled input whose rows are not kept has no window: its pixels repeat.
        let (src, window) = if UP && part.upsampled {
            (kept.rows(i)?, kept_window(p, x0, part.channels, k_offset))
        } else {
            (part.data, plain_window::<UP>(p, parts.len(), part, y, x0, k_offset))
        };
        if !windows.push(src, window) {
            return None;
        }
        k_offset += part.channels;
    }
    Some(windows)
}

/// The window of the one `c`-channel input of an interior pixel pair
/// without dilation: `k` rows `row_stride` apart, each one run of `k`
/// pixels (a kernel row's taps are adjacent pixels, their reduction
/// indices adjacent too).
#[inline(always)]
fn kernel_rows(p: &Conv<'_>, start: usize, row_stride: usize, c: usize) -> Window {
    let k = p.kernel;
    Window {
        start,
        row_stride,
        rows: k,
        tap_stride: 0,
        taps: 1,
        run: k * c,
        k_stride: k * c,
        k_offset: 0,
        pixel_step: c,
    }
}

/// The window of one `c`-channel input of an interior pixel pair read tap by
/// tap: `k` rows `row_stride` apart, `k` taps of `c` values `d · c` apart in
/// each, landing at reduction index `k_offset` within each tap.
#[inline(always)]
fn tap_by_tap(p: &Conv<'_>, start: usize, row_stride: usize, c: usize, k_offset: usize) -> Window {
    Window {
        start,
        row_stride,
        rows: p.kernel,
        tap_stride: p.dilation * c,
        taps: p.kernel,
        run: c,
        k_stride: p.in_channels,
        k_offset,
        pixel_step: c,
    }
}

/// The kernel rows of the current output row of each upsampled input,
/// written out at full side (each input pixel twice, [`super::upsample::double_row`]):
/// row `ky` of input `i` at `offset[i] + ky · size · channels`, so that the
/// interior gather reads them as one window, like any other input. A row is
/// written again only when the input row it shows changes (every other
/// output row for dilation 1).
struct KeptRows<'b> {
    values: &'b mut [i16],
    /// Where input `i`'s rows start and their length, if they fit.
    offset: [Option<(usize, usize)>; 2],
    /// The input row each kernel row holds now.
    holds: [[usize; MAX_ROWS_KEPT]; 2],
}

impl<'b> KeptRows<'b> {
    /// Room in `values` for every upsampled input whose rows fit, in order.
    fn new(p: &Conv<'_>, parts: &[Part<'_>], values: &'b mut [i16]) -> Self {
        let mut offset = [None; 2];
        let mut used = 0;
        for (slot, part) in offset.iter_mut().zip(parts) {
            let need = p.kernel * p.size * part.channels;
            if part.upsampled && p.kernel <= MAX_ROWS_KEPT && used + need <= values.len() {
                *slot = Some((used, need));
                used += need;
            }
        }
        Self {
            values,
            offset,
            holds: [[usize::MAX; MAX_ROWS_KEPT]; 2],
        }
    }

    /// Brings every kept kernel row up to output row `y`.
    fn advance(&mut self, p: &Conv<'_>, parts: &[Part<'_>], y: usize) {
        let (n, k, d) = (p.size, p.kernel, p.dilation);
        let pad = k / 2 * d;
        for (i, part) in parts.iter().enumerate() {
            let (Some((start, _)), Some(holds)) = (self.offset.get(i).copied().flatten(), self.holds.get_mut(i)) else {
                continue;
            };
            let (c, half) = (part.channels, part.side);
            for (ky, held) in holds.iter_mut().enumerate().take(k) {
                let iy = (y + ky * d).wrapping_sub(pad);
                if iy >= n || *held == iy / 2 {
                    continue;
                }
                let from = iy / 2 * half * c;
                let to = start + ky * n * c;
                if let (Some(src), Some(dst)) = (
                    part.data.get(from..from + half * c),
                    self.values.get_mut(to..to + n * c),
                ) {
                    super::upsample::double_row(c, src, dst);
                    *held = iy / 2;
                }
            }
        }
    }

    /// Input `i`'s kept rows, if it has them.
    fn rows(&self, i: usize) -> Option<&[i16]> {
        let (start, len) = self.offset.get(i).copied().flatten()?;
        self.values.get(start..start + len)
    }
}

/// The interior columns of the adjacent pixels `(y, x0)`, `(y, x0 + 1)` from
/// an upsampled input (every tap inside): one [`Columns::put_window`] per
/// tap, both pixels reading one pixel of the input or two neighbouring
/// ones. Returns false if a window was refused.
#[inline(always)]
fn upsampled_window<const UP: bool>(
    p: &Conv<'_>,
    part: &Part<'_>,
    y: usize,
    x0: usize,
    k_offset: usize,
    columns: &mut Columns,
) -> bool {
    let (k, d) = (p.kernel, p.dilation);
    let pad = k / 2 * d;
    let mut all = true;
    for ky in 0..k {
        let iy = y + ky * d - pad;
        for kx in 0..k {
            let tap = part.pair_tap::<UP>(iy, x0 + kx * d - pad, (ky * k + kx) * p.in_channels + k_offset);
            all &= columns.put_window(part.data, &tap);
        }
    }
    all
}

/// The columns of the adjacent pixels `(y, x0)`, `(y, x0 + 1)` when some of
/// their taps fall in the padding: every kernel row outside is zeros; in a
/// row inside, each tap inside for both pixels is one [`Columns::put_window`]
/// run per input, a tap inside for one pixel a [`Columns::put_run`], a tap
/// outside for both zeros. Returns false (nothing trusted) if a window was refused.
#[inline(always)]
fn border_pair<const UP: bool>(p: &Conv<'_>, parts: &[Part<'_>], y: usize, x0: usize, columns: &mut Columns) -> bool {
    let (n, k, d, cin) = (p.size, p.kernel, p.dilation, p.in_channels);
    let pad = k / 2 * d;
    // Raw inputs, padding the zero point (as in `gather`).
    let padding = p.input_zero_point as i16;
    for ky in 0..k {
        let iy = (y + ky * d).wrapping_sub(pad);
        let row_k = ky * k * cin;
        if iy >= n {
            columns.put_fill(0, row_k, k * cin, padding);
            columns.put_fill(1, row_k, k * cin, padding);
            continue;
        }
        for kx in 0..k {
            let k0 = row_k + kx * cin;
            let ix0 = (x0 + kx * d).wrapping_sub(pad);
            let ix1 = ix0.wrapping_add(1);
            let (in0, in1) = (ix0 < n, ix1 < n);
            let mut k_part = k0;
            for part in parts {
                let c = part.channels;
                if in0 && in1 {
                    if !columns.put_window(part.data, &part.pair_tap::<UP>(iy, ix0, k_part)) {
                        return false;
                    }
                } else {
                    for (pixel, (inside, ix)) in [(in0, ix0), (in1, ix1)].into_iter().enumerate() {
                        // Outside, `iy` or `ix` has wrapped below zero: the index is formed
                        // with wrapping arithmetic (no overflow) and used only inside.
                        let at = part.at::<UP>(iy, ix);
                        match part.data.get(at..at.wrapping_add(c)) {
                            Some(src) if inside => columns.put_run(pixel, k_part, src),
                            _ => columns.put_fill(pixel, k_part, c, padding),
                        }
                    }
                }
                k_part += c;
            }
        }
    }
    true
}

/// Fast path: output pixels two at a time. Their int16 columns are gathered
/// once (padding decided there, so the multiply loop has no border tests;
/// raw inputs, the zero point folded into the bias as `z · Σw`),
/// then every four output channels are one [`mac::Mac::tile_4x2`] tile where
/// the target prefers quads (AVX2; on the Cortex-M7 all are pairs; the
/// rest [`mac::dot_2x2`] pairs), requantized at the tile's end.
pub fn conv2d(p: &Conv<'_>, inputs: &[&[i16]], out: &mut [i16]) -> Result<(), Error> {
    p.check(inputs, out.len())?;
    let half_range = check_accumulation(p)?;
    check_inputs(p, inputs)?;
    let mut kept = [0i16; UPSAMPLED_ROW_VALUES];
    let target = Target::Apart { inputs, out };
    run_fast(p, target, &mut kept, half_range);
    Ok(())
}

/// [`conv2d`] writing its output over its first input, which must have the
/// output's shape (`out_channels` channels, read as it is, not upsampled):
/// output row `y` is computed into `held` and copied over input row `y` once
/// no later output row reads it, `pad = kernel / 2 · dilation` rows on, so
/// `held` takes `(pad + 1) · size · out_channels` values
/// ([`crate::arch::held_row_values`]). The same outputs as [`conv2d`], for
/// one tensor's memory instead of two; `second` is the other input (empty
/// for none). The kernel rows of an upsampled `second` are kept in `kept`
/// if it holds them (else read tap by tap).
pub fn conv2d_over_first(
    p: &Conv<'_>,
    first: &mut [i16],
    second: &[i16],
    held: &mut [i16],
    kept: &mut [i16],
) -> Result<(), Error> {
    check_over_first(p, first, second, held)?;
    let half_range = check_accumulation(p)?;
    check_inputs(p, &[first, second])?;
    conv2d_over_first_of_parsed_blob(p, first, second, held, kept, half_range)
}

/// [`conv2d`] for parameters of a blob [`Weights::parse`](crate::Weights::parse)
/// accepted: the parser has proven every channel's accumulation bound, so
/// it is not summed again on every call (on the Cortex-M7 that pass over
/// the weights cost 0.4 M instructions per inference, 0.7 %), and the
/// inputs are the model's own, every one clamped to the width by the op
/// that wrote it (the raster is int8). The kernel rows of upsampled inputs
/// are kept in `kept` (the model's arena) if it holds them. `half_range`:
/// the parser found every channel's bound below `2^30`
/// ([`crate::Weights::sums_below_half_range`]).
pub(crate) fn conv2d_of_parsed_blob(
    p: &Conv<'_>,
    inputs: &[&[i16]],
    out: &mut [i16],
    kept: &mut [i16],
    half_range: bool,
) -> Result<(), Error> {
    p.check(inputs, out.len())?;
    let target = Target::Apart { inputs, out };
    run_fast(p, target, kept, half_range);
    Ok(())
}

/// [`conv2d_over_first`] for parameters of a parsed blob (as [`conv2d_of_parsed_blob`]).
pub(crate) fn conv2d_over_first_of_parsed_blob(
    p: &Conv<'_>,
    first: &mut [i16],
    second: &[i16],
    held: &mut [i16],
    kept: &mut [i16],
    half_range: bool,
) -> Result<(), Error> {
    check_over_first(p, first, second, held)?;
    let target = Target::OverFirst { first, second, held };
    run_fast(p, target, kept, half_range);
    Ok(())
}

/// [`Error::Shape`] unless `first` can take [`conv2d_over_first`]'s output
/// and `held` its held-back rows.
fn check_over_first(p: &Conv<'_>, first: &[i16], second: &[i16], held: &[i16]) -> Result<(), Error> {
    let inputs = [first, second];
    let inputs = if second.is_empty() { &inputs[..1] } else { &inputs[..] };
    p.check(inputs, first.len())?;
    let held_values = (p.kernel / 2)
        .checked_mul(p.dilation)
        .and_then(|pad| pad.checked_add(1))
        .and_then(|rows| rows.checked_mul(p.size * p.out_channels));
    let fits =
        !p.upsampled[0] && p.input_layout == Layout::ChannelsLast && held_values.is_some_and(|v| held.len() >= v);
    if fits {
        Ok(())
    } else {
        Err(Error::Shape)
    }
}

/// [`Error::Overflow`] if some input could wrap an output channel's `i32`
/// accumulator ([`crate::quant::accumulation_fits`]); a parsed blob never
/// does, `Weights::parse` checks the same bound. With the bound, none of the
/// kernels' `wrapping_*` adds (nor `SMLAD`) ever wraps. Else whether every
/// bound is below `2^30` too ([`crate::quant::HALF_RANGE`]).
fn check_accumulation(p: &Conv<'_>) -> Result<bool, Error> {
    use crate::quant::{largest_accumulation_bound, WeightBytes, HALF_RANGE};
    // One pass over the weights: a channel overflows exactly when the largest bound does.
    let largest = largest_accumulation_bound(
        p.weights,
        WeightBytes::I16,
        p.depth(),
        p.bias,
        p.input_zero_point,
        p.activations,
    );
    if largest > i32::MAX as u128 {
        Err(Error::Overflow)
    } else {
        Ok(largest < HALF_RANGE)
    }
}

/// [`Error::ActivationRange`] if an input lies outside the activations'
/// width, for which the accumulation bound would not hold.
fn check_inputs(p: &Conv<'_>, inputs: &[&[i16]]) -> Result<(), Error> {
    if inputs.iter().all(|part| p.activations.holds_all(part)) {
        Ok(())
    } else {
        Err(Error::ActivationRange)
    }
}

/// Where a convolution's output goes.
enum Target<'t, 'i> {
    /// A tensor of its own, beside the inputs.
    Apart {
        inputs: &'t [&'i [i16]],
        out: &'t mut [i16],
    },
    /// Over the first input, rows waiting in `held` ([`conv2d_over_first`]).
    OverFirst {
        first: &'t mut [i16],
        second: &'t [i16],
        held: &'t mut [i16],
    },
}

/// The fast path on checked parameters: one compiled copy for every entry
/// point and both targets (per layer, a call).
#[inline(never)]
fn run_fast(p: &Conv<'_>, target: Target<'_, '_>, kept: &mut [i16], half_range: bool) {
    mac::with_vector_extensions(Fast {
        p,
        target,
        kept,
        half_range,
    });
}

/// [`conv2d_checked`] as a [`mac::Kernel`], so that it is compiled for the host's vector extension.
struct Fast<'p, 'a, 't, 'i, 'k> {
    p: &'p Conv<'a>,
    target: Target<'t, 'i>,
    kept: &'k mut [i16],
    half_range: bool,
}

impl mac::Kernel for Fast<'_, '_, '_, '_, '_> {
    type Output = ();
    #[inline(always)]
    fn run<M: mac::Mac>(self) {
        conv2d_checked::<M>(self.p, self.target, self.kept, self.half_range)
    }
}

/// [`conv2d`] once `check` has passed.
#[inline(always)]
fn conv2d_checked<M: mac::Mac>(p: &Conv<'_>, target: Target<'_, '_>, kept_values: &mut [i16], half_range: bool) {
    let (depth, outs) = (p.depth().max(1), p.out_channels);
    let (act_min, act_max) = (
        p.activations.output_min(p.relu, p.output_zero_point),
        p.activations.max(),
    );
    let mut channels = [Channel::default(); MAX_OUT_CHANNELS];
    // The columns hold raw inputs (padding: the zero point), so
    // `Σ w · (x − z) = Σ w · x − z · Σ w`: the second term joins the bias,
    // and the gathers subtract nothing.
    let row_bytes = (2 * depth).max(1);
    for ((co, ch), row) in channels
        .iter_mut()
        .enumerate()
        .take(outs)
        .zip(p.weights.chunks_exact(row_bytes))
    {
        *ch = Channel {
            bias: le_i32(p.bias, co).wrapping_sub(p.input_zero_point.wrapping_mul(mac::sum_halves(row))),
            requantizer: Requantizer::new(le_i32(p.requant, 2 * co), le_i32(p.requant, 2 * co + 1)),
        };
    }
    // The wide tile where the target has one and takes this convolution,
    // else quads where it takes them, then pairs.
    let mut plan = M::Plan::new();
    let output = mac::Output {
        zero_point: p.output_zero_point,
        min: act_min,
        max: act_max,
    };
    let channels_used = channels.get(..outs).unwrap_or(&[]);
    let wide = (M::WIDE && M::plan_wide(&mut plan, p.weights, depth, channels_used, output)).then_some(&plan);
    let mut quad_params = [Quad::default(); MAX_OUT_CHANNELS / 4];
    let quad_count = if M::QUADS && wide.is_none() { outs / 4 } else { 0 };
    for (q, ch) in quad_params.iter_mut().zip(channels.chunks_exact(4)).take(quad_count) {
        *q = Quad::new(
            [ch[0].bias, ch[1].bias, ch[2].bias, ch[3].bias],
            [
                ch[0].requantizer,
                ch[1].requantizer,
                ch[2].requantizer,
                ch[3].requantizer,
            ],
            p.output_zero_point,
            [act_min, act_max],
        );
    }
    // The channels after the quads, two at a time.
    let mut pair_params = [Pair::default(); MAX_OUT_CHANNELS / 2];
    let paired = channels.get(4 * quad_count..outs).unwrap_or(&[]).chunks_exact(2);
    for (pair, ch) in pair_params.iter_mut().zip(paired) {
        *pair = Pair::new(
            [ch[0].bias, ch[1].bias],
            [ch[0].requantizer, ch[1].requantizer],
            p.output_zero_point,
            [act_min, act_max],
        );
        if half_range {
            *pair = pair.with_sums_below_half_range();
        }
    }
    // Where every output channel is in a pair within half range, a pixel
    // pair's channels can run in one loop (`mac::pairs_of_window`).
    let half_range_pairs = (quad_count == 0 && outs % 2 == 0)
        .then(|| mac::HalfRangePairs::new(pair_params.get(..outs / 2).unwrap_or(&[])))
        .flatten();
    let decoded = Decoded {
        wide,
        channels: &channels,
        quads: &quad_params,
        quad_count,
        pairs: &pair_params,
        half_range_pairs,
        act_min,
        act_max,
    };
    if p.upsampled.iter().any(|&u| u) {
        all_rows::<M, true>(p, target, kept_values, &decoded);
    } else {
        all_rows::<M, false>(p, target, kept_values, &decoded);
    }
}

/// A convolution's per-channel parameters, decoded once per call.
struct Decoded<'c, P> {
    /// The wide tile's plan, if the target took the convolution.
    wide: Option<&'c P>,
    channels: &'c [Channel; MAX_OUT_CHANNELS],
    quads: &'c [Quad; MAX_OUT_CHANNELS / 4],
    quad_count: usize,
    /// The channels after the quads, two at a time.
    pairs: &'c [Pair; MAX_OUT_CHANNELS / 2],
    /// Every output channel, if they all are in pairs within half range.
    half_range_pairs: Option<mac::HalfRangePairs<'c>>,
    act_min: i32,
    act_max: i32,
}

impl Target<'_, '_> {
    /// The inputs, and where output row `y` is written: its place in the
    /// output, or over the first input its slot in `held` (row `y` of
    /// `slots` rows, reused in turn).
    #[inline(always)]
    fn inputs_and_row(&mut self, y: usize, row_values: usize, slots: usize) -> ([&[i16]; 2], usize, &mut [i16]) {
        match self {
            Target::Apart { inputs, out } => {
                let at = y * row_values;
                let both = [
                    inputs.first().copied().unwrap_or(&[]),
                    inputs.get(1).copied().unwrap_or(&[]),
                ];
                (both, inputs.len(), out.get_mut(at..at + row_values).unwrap_or(&mut []))
            }
            Target::OverFirst { first, second, held } => {
                let at = y.checked_rem(slots).unwrap_or(0) * row_values;
                let count = if second.is_empty() { 1 } else { 2 };
                (
                    [&**first, second],
                    count,
                    held.get_mut(at..at + row_values).unwrap_or(&mut []),
                )
            }
        }
    }

    /// Over the first input, copies held output row `y` to its place.
    #[inline(always)]
    fn write_back(&mut self, y: usize, row_values: usize, slots: usize) {
        if let Target::OverFirst { first, held, .. } = self {
            let slot = y.checked_rem(slots).unwrap_or(0) * row_values;
            if let (Some(dst), Some(src)) = (
                first.get_mut(y * row_values..(y + 1) * row_values),
                held.get(slot..slot + row_values),
            ) {
                dst.copy_from_slice(src);
            }
        }
    }
}

/// Every output row of [`conv2d_checked`] into `target`, with the
/// per-channel parameters decoded; `UP`: some input is read through an upsampling.
///
/// Over the first input, output row `y` waits in `held` until input row
/// `y` is read no more: after output row `y + pad` (`pad = kernel / 2 ·
/// dilation`, which `check_over_first` has bounded: `held` holds
/// `pad + 1` rows). One loop for both targets, so the row's code is
/// compiled once.
#[inline(always)]
fn all_rows<M: mac::Mac, const UP: bool>(
    p: &Conv<'_>,
    mut target: Target<'_, '_>,
    kept_values: &mut [i16],
    decoded: &Decoded<'_, M::Plan>,
) {
    let (n, row_values) = (p.size, p.size * p.out_channels);
    let over_first = matches!(target, Target::OverFirst { .. });
    let pad = if over_first {
        (p.kernel / 2).saturating_mul(p.dilation)
    } else {
        0
    };
    let slots = pad.saturating_add(1);
    let mut columns = Columns::new();
    let mut band = Band::new();
    let mut kept = {
        let (inputs, count, _) = target.inputs_and_row(0, row_values, slots);
        let (parts, count) = p.parts(inputs.get(..count).unwrap_or(&[]));
        KeptRows::new(p, parts.get(..count).unwrap_or(&[]), kept_values)
    };
    for y in 0..n {
        {
            let (inputs, count, out_row) = target.inputs_and_row(y, row_values, slots);
            let (parts, count) = p.parts(inputs.get(..count).unwrap_or(&[]));
            let parts = parts.get(..count).unwrap_or(&[]);
            // The band reads the inputs themselves: the kept rows only where
            // it does not take the row (`KeptRows::advance` brings in whatever
            // row a slot lacks, whichever rows came before).
            let banded = match decoded.wide {
                Some(plan) if M::WIDE => banded_row::<M, UP>(p, parts, plan, &mut band, y, out_row),
                _ => false,
            };
            if !banded {
                if UP {
                    kept.advance(p, parts, y);
                }
                match decoded.wide {
                    Some(plan) if M::WIDE => row_wide::<M, UP>(p, parts, &kept, plan, &mut columns, y, out_row),
                    _ => row::<M, UP>(p, parts, &kept, decoded, &mut columns, y, out_row),
                }
            }
        }
        if over_first {
            if let Some(done) = y.checked_sub(pad) {
                target.write_back(done, row_values, slots);
            }
        }
    }
    if over_first {
        for y in n.saturating_sub(pad)..n {
            target.write_back(y, row_values, slots);
        }
    }
}

/// Output row `y` of [`conv2d_checked`] into `out` (`size · out_channels` values).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn row<M: mac::Mac, const UP: bool>(
    p: &Conv<'_>,
    parts: &[Part<'_>],
    kept: &KeptRows<'_>,
    decoded: &Decoded<'_, M::Plan>,
    columns: &mut Columns,
    y: usize,
    out: &mut [i16],
) {
    let (n, depth, outs) = (p.size, p.depth().max(1), p.out_channels);
    let Decoded {
        quad_count,
        half_range_pairs,
        ..
    } = *decoded;
    // The two output pixels of a tile, written back together.
    let mut pixels = [[0i16; MAX_OUT_CHANNELS]; 2];
    // Where the target reads 3x3 windows of a single input straight from it
    // (`mac::reads_windows`: the Cortex-M7's unrolled tiles), interior pairs
    // skip the gather. Only with whole channel pairs: quads and an odd last
    // channel read the columns.
    let single = match parts {
        [part] if !UP && p.kernel == 3 && p.dilation == 1 && p.input_layout == Layout::ChannelsLast => Some(part),
        _ => None,
    };
    let windows = single
        .filter(|part| quad_count == 0 && outs % 2 == 0 && mac::reads_windows(part.channels, n))
        .filter(|_| y >= 1 && y + 1 < n);
    for x in (0..n).step_by(2) {
        // An odd last column computes its pixel twice and keeps one.
        let x1 = (x + 1).min(n - 1);
        // The input from the pair's window's top-left pixel on, if read in place.
        let window = windows
            .filter(|_| x >= 1 && x + 2 < n)
            .and_then(|part| part.data.get(((y - 1) * n + x - 1) * part.channels..))
            .map(|src| (src, part_channels(single)));
        if window.is_none() {
            gather::<UP>(p, parts, kept, y, [x, x1], columns);
        }
        // Adjacent output pixels are adjacent in the output: written in
        // place; an odd last column goes through the scratch pixels.
        let first = x * outs;
        let [scratch0, scratch1] = &mut pixels;
        let (px0, px1): (&mut [i16], &mut [i16]) = match out.get_mut(first..first + 2 * outs) {
            Some(both) if x1 == x + 1 => both.split_at_mut(outs.min(both.len())),
            _ => (&mut scratch0[..], &mut scratch1[..]),
        };
        // Every channel pair in one loop where the target has one for the
        // shape; else four output channels at a time, then a pair, then a
        // single one.
        let all_pairs = half_range_pairs.is_some_and(|pairs| match window {
            Some((src, c)) => mac::pairs_of_window(src, c, n, p.weights, pairs, px0, px1),
            None => mac::pairs_of_columns(columns, depth, p.weights, pairs, px0, px1),
        });
        if !all_pairs {
            channels_one_by_one::<M>(p, decoded, columns, window, px0, px1);
        }
        if x1 == x {
            if let (Some(dst), Some(src)) = (out.get_mut(first..first + outs), scratch0.get(..outs)) {
                if dst.len() == src.len() {
                    dst.copy_from_slice(src);
                }
            }
        }
    }
}

/// A pixel pair's output channels tile by tile, where
/// [`mac::pairs_of_window`] or [`mac::pairs_of_columns`] did not take them:
/// four channels at a time, then a pair, then a single one.
#[inline(always)]
fn channels_one_by_one<M: mac::Mac>(
    p: &Conv<'_>,
    decoded: &Decoded<'_, M::Plan>,
    columns: &Columns,
    window: Option<(&[i16], usize)>,
    px0: &mut [i16],
    px1: &mut [i16],
) {
    let (n, depth, outs) = (p.size, p.depth().max(1), p.out_channels);
    let Decoded {
        channels,
        quads: quad_params,
        quad_count,
        pairs: pair_params,
        act_min,
        act_max,
        ..
    } = *decoded;
    let requantize = |ch: &Channel, sum: i32| {
        ch.requantizer
            .to_activation(ch.bias.wrapping_add(sum), p.output_zero_point, act_min, act_max)
    };
    let mut quads = p.weights.chunks_exact((8 * depth).max(1));
    let outputs = px0.chunks_exact_mut(4).zip(px1.chunks_exact_mut(4));
    for (((o0, o1), four), q) in outputs.zip(quads.by_ref()).zip(quad_params).take(quad_count) {
        let Some((a, b)) = four.split_at_checked(4 * depth) else {
            continue;
        };
        let (Some((w0, w1)), Some((w2, w3))) = (a.split_at_checked(2 * depth), b.split_at_checked(2 * depth)) else {
            continue;
        };
        let [r0, r1] = M::tile_4x2(columns, depth, [w0, w1, w2, w3], q);
        o0.copy_from_slice(&r0);
        o1.copy_from_slice(&r1);
    }
    let done = 4 * quad_count;
    let rest = p.weights.get(2 * done * depth..).unwrap_or(&[]);
    let mut pairs = rest.chunks_exact((4 * depth).max(1));
    let tail0 = px0.get_mut(done..).unwrap_or(&mut []);
    let tail1 = px1.get_mut(done..).unwrap_or(&mut []);
    let outputs = tail0.chunks_exact_mut(2).zip(tail1.chunks_exact_mut(2));
    for (((o0, o1), rows), pair) in outputs.zip(pairs.by_ref()).zip(pair_params) {
        let sums = match window {
            Some((src, c)) => mac::dot_2x2_window(src, c, n, rows),
            None => M::dot_2x2_rows(columns, depth, rows),
        };
        let [r0, r1] = M::requantize_pair(pair, sums);
        o0.copy_from_slice(&r0);
        o1.copy_from_slice(&r1);
    }
    // An odd last channel: a tile with the same weights twice.
    if outs % 2 == 1 {
        let (w, co) = (pairs.remainder(), outs - 1);
        let [s00, s01, ..] = M::dot_2x2(columns, depth, w, w);
        if let (Some(c), Some(o0), Some(o1)) = (channels.get(co), px0.get_mut(co), px1.get_mut(co)) {
            (*o0, *o1) = (requantize(c, s00), requantize(c, s01));
        }
    }
}

/// The input rows the wide tile reads a row's pixel pairs from
/// ([`banded_row`]): each row `size + 2 · pad` pixels wide, the pixel's
/// channels of every input side by side (an upsampled input's pixel
/// `(y / 2, x / 2)` at `(y, x)`), `pad` pixels of the zero point on both
/// sides, a row in the padding all zero point. So the border pairs read
/// their padding as the interior ones read their inputs, with no gathers
/// (those took a third of a map's time on the host), and the decoder's
/// two inputs read as one. [`BAND_VALUES`] of them: none on the Cortex-M7.
struct Band {
    values: [i16; BAND_VALUES],
    /// Without dilation, the band is a ring of `kernel` rows, input row `j −
    /// pad` in slot `j % kernel` and again in slot `j % kernel + kernel`, so
    /// an output row's `kernel` input rows are always adjacent: the rows
    /// `j < next` are in.
    next: usize,
}

impl Band {
    const fn new() -> Self {
        Self {
            values: [0; BAND_VALUES],
            next: 0,
        }
    }
}

/// Writes input row `iy` (any `usize`: a row in the padding wraps past `n`)
/// into `dst` as [`Band`] holds it.
#[inline(always)]
fn fill_band_row<const UP: bool>(parts: &[Part<'_>], n: usize, pad: usize, iy: usize, padding: i16, dst: &mut [i16]) {
    let c: usize = parts.iter().map(|part| part.channels).sum();
    if iy >= n {
        dst.fill(padding);
        return;
    }
    let (left, rest) = dst.split_at_mut((pad * c).min(dst.len()));
    let (middle, right) = rest.split_at_mut((n * c).min(rest.len()));
    left.fill(padding);
    right.fill(padding);
    if let [part] = parts {
        if !(UP && part.upsampled) {
            let at = part.at::<UP>(iy, 0);
            if let Some(src) = part.data.get(at..at + n * c) {
                middle.copy_from_slice(src);
            }
            return;
        }
    }
    for (x, pixel) in middle.chunks_exact_mut(c.max(1)).enumerate() {
        let mut offset = 0;
        for part in parts {
            let at = part.at::<UP>(iy, x);
            if let (Some(dst), Some(src)) = (
                pixel.get_mut(offset..offset + part.channels),
                part.data.get(at..at + part.channels),
            ) {
                mac::copy_in_eights(dst, src);
            }
            offset += part.channels;
        }
    }
}

/// Output row `y` of [`conv2d_checked`] into `out` through the wide tile
/// reading every pixel pair's windows from `band` ([`Band`]): the rows
/// of `y`'s kernel brought in (without dilation only the one not in yet;
/// rows are taken in order from `y = 0`), then one window a kernel row.
/// For channels-last inputs and an even side, a dilated convolution with
/// one input read as it is; false, nothing written, otherwise (then
/// [`row_wide`] gathers the border pairs).
#[inline(always)]
fn banded_row<M: mac::Mac, const UP: bool>(
    p: &Conv<'_>,
    parts: &[Part<'_>],
    plan: &M::Plan,
    band: &mut Band,
    y: usize,
    out: &mut [i16],
) -> bool {
    let (n, k, d) = (p.size, p.kernel, p.dilation);
    let pad = k / 2 * d;
    let c: usize = parts.iter().map(|part| part.channels).sum();
    let row_values = (n + 2 * pad) * c;
    let plain = matches!(parts, [part] if !(UP && part.upsampled));
    let rows_held = if d == 1 { 2 * k } else { k };
    let fits = p.input_layout == Layout::ChannelsLast
        && !parts.is_empty()
        && c == p.in_channels
        && (d == 1 || plain)
        && n.is_multiple_of(2)
        && rows_held * row_values <= band.values.len()
        && row_values > 0;
    if !fits {
        return false;
    }
    // Raw inputs: the padding is the zero point itself (as in `gather`).
    let padding = p.input_zero_point as i16;
    let start = if d == 1 {
        if y == 0 {
            band.next = 0;
        }
        let Some((ring, mirror)) = band.values.split_at_mut_checked(k * row_values) else {
            return false;
        };
        while band.next < y + k {
            let j = band.next;
            let slot = (j % k) * row_values..(j % k + 1) * row_values;
            if let (Some(dst), Some(again)) = (ring.get_mut(slot.clone()), mirror.get_mut(slot)) {
                fill_band_row::<UP>(parts, n, pad, j.wrapping_sub(pad), padding, dst);
                again.copy_from_slice(dst);
            }
            band.next += 1;
        }
        y % k * row_values
    } else {
        for (ky, dst) in band.values.chunks_exact_mut(row_values).take(k).enumerate() {
            fill_band_row::<UP>(parts, n, pad, (y + ky * d).wrapping_sub(pad), padding, dst);
        }
        0
    };
    // Every input's channels side by side: the band is one `c`-channel input.
    let window = if d == 1 {
        kernel_rows(p, start, row_values, c)
    } else {
        tap_by_tap(p, start, row_values, c, 0)
    };
    let mut windows = mac::Windows::default();
    windows.push(&band.values, window)
        && out
            .get_mut(..n * p.out_channels)
            .is_some_and(|row| M::tile_wide_windows(&windows, n / 2, plan, row))
}

/// Output row `y` of [`conv2d_checked`] into `out` through the wide tile
/// (the host's, [`mac::Mac::tile_wide`]): the interior pairs reading their
/// windows straight from the inputs ([`wide_interior`]), the others from
/// gathered columns. Apart from [`row`], whose code the Cortex-M7 runs.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn row_wide<M: mac::Mac, const UP: bool>(
    p: &Conv<'_>,
    parts: &[Part<'_>],
    kept: &KeptRows<'_>,
    plan: &M::Plan,
    columns: &mut Columns,
    y: usize,
    out: &mut [i16],
) {
    let (n, outs) = (p.size, p.out_channels);
    let inner = if p.input_layout == Layout::ChannelsLast {
        wide_interior::<M, UP>(p, parts, kept, plan, y, out)
    } else {
        0..0
    };
    // The two output pixels of an odd last column's pair.
    let mut pixels = [[0i16; MAX_OUT_CHANNELS]; 2];
    for x in (0..n).step_by(2).filter(|x| !inner.contains(x)) {
        let x1 = (x + 1).min(n - 1);
        gather::<UP>(p, parts, kept, y, [x, x1], columns);
        let first = x * outs;
        let [scratch0, scratch1] = &mut pixels;
        match out.get_mut(first..first + 2 * outs) {
            Some(both) if x1 == x + 1 => {
                let (px0, px1) = both.split_at_mut(outs.min(both.len()));
                M::tile_wide(columns, plan, px0, px1);
            }
            _ => {
                M::tile_wide(columns, plan, scratch0, scratch1);
                if let (Some(dst), Some(src)) = (out.get_mut(first..first + outs), scratch0.get(..outs)) {
                    if dst.len() == src.len() {
                        dst.copy_from_slice(src);
                    }
                }
            }
        }
    }
}

/// The interior pixel pairs of output row `y` through the wide tile
/// reading their windows in place ([`mac::Mac::tile_wide_windows`]):
/// the columns `x` of the pairs written (even, every tap of both pixels
/// inside), or an empty range where the row has none or the tile refuses.
#[inline(always)]
fn wide_interior<M: mac::Mac, const UP: bool>(
    p: &Conv<'_>,
    parts: &[Part<'_>],
    kept: &KeptRows<'_>,
    plan: &M::Plan,
    y: usize,
    out: &mut [i16],
) -> core::ops::Range<usize> {
    let (n, pad) = (p.size, p.kernel / 2 * p.dilation);
    // Pairs `(x, x + 1)` from the first even `x >= pad` while `x + 1 + pad < n`.
    let first = pad.next_multiple_of(2);
    let pairs = n.saturating_sub(pad + 1 + first).div_ceil(2);
    if pairs == 0 || !interior_pair(p, y, [first, first + 1]) {
        return 0..0;
    }
    let end = first + 2 * pairs;
    let Some(windows) = interior_windows::<UP>(p, parts, kept, y, first) else {
        return 0..0;
    };
    let written = out
        .get_mut(first * p.out_channels..end * p.out_channels)
        .is_some_and(|row| M::tile_wide_windows(&windows, pairs, plan, row));
    if written {
        first..end
    } else {
        0..0
    }
}

/// Reference: every output, every tap, padding read as the zero point,
/// `i64` accumulation, requantization from its exact definition.
pub fn conv2d_reference(p: &Conv<'_>, inputs: &[&[i16]], out: &mut [i16]) -> Result<(), Error> {
    p.check(inputs, out.len())?;
    let (n, k, d) = (p.size as i64, p.kernel as i64, p.dilation as i64);
    let value = |c: usize, y: i64, x: i64| -> i64 {
        if y < 0 || y >= n || x < 0 || x >= n {
            return p.input_zero_point as i64;
        }
        let mut c = c;
        for (i, part) in inputs.iter().enumerate() {
            // An upsampled input: output cell (y, x) reads pixel (y / 2, x / 2).
            let (side, y, x) = if p.upsampled.get(i).copied().unwrap_or(false) {
                (n / 2, y / 2, x / 2)
            } else {
                (n, y, x)
            };
            let cells = (side * side) as usize;
            let at = (y * side + x) as usize;
            let channels = part.len() / cells;
            if c < channels {
                let index = match p.input_layout {
                    Layout::ChannelsLast => at * channels + c,
                    Layout::ChannelsFirst => c * cells + at,
                };
                return part[index] as i64;
            }
            c -= channels;
        }
        unreachable!("channel past the inputs")
    };
    for co in 0..p.out_channels {
        for y in 0..n {
            for x in 0..n {
                let mut acc = le_i32(p.bias, co) as i64;
                for ky in 0..k {
                    for kx in 0..k {
                        for ci in 0..p.in_channels {
                            let w_index = (((co as i64 * k + ky) * k + kx) * p.in_channels as i64 + ci as i64) as usize;
                            let w = i16::from_le_bytes([p.weights[2 * w_index], p.weights[2 * w_index + 1]]) as i64;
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
                let q = (scaled as i64 + p.output_zero_point as i64).clamp(
                    p.activations.output_min(p.relu, p.output_zero_point) as i64,
                    p.activations.max() as i64,
                );
                out[(y * n + x) as usize * p.out_channels + co] = q as i16;
            }
        }
    }
    Ok(())
}
