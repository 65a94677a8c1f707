//! The x86-64 back end: the convolution and the addition compiled for AVX2
//! (and AVX-VNNI, or AVX-512 VNNI), chosen at run time by
//! [`super::with_vector_extensions`].
//!
//! Convolutions whose output channels come in whole groups of eight take
//! the wide tile ([`Mac::tile_wide`]): the weights are laid out once per
//! call ([`Wide`]) as, per group of eight channels and pair of reduction
//! indices, the eight channels' two weights as one 32-bit word; each pair
//! of a pixel's column values is then broadcast to all eight lanes and one
//! `vpmaddwd` (or `vpdpwssd`) accumulates 16 MACs into the eight channels'
//! sums, which leave the loop as a vector of outputs: no reduction across
//! lanes, and eight outputs requantized at a time. With AVX-512 VNNI a
//! 512-bit vector holds two reduction pairs of the eight channels
//! ([`Wide::pair_words`]), a pixel's four values broadcast as one 64-bit
//! word, so one `vpdpwssd` accumulates 32 MACs ([`tile_wide_zmm`]).

use super::{Channel, Columns, Kernel, Mac, Output, Quad, Windows, HALVES};
use crate::arch::{LayerKind, LAYERS, LAYER_COUNT};
use crate::ops::cdf_head::{step_bits, Lanes, BINS};
use core::arch::x86_64::*;
use fixed::types::U5F3;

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

/// Whether the CPU has what [`run_avx512_vnni`] is compiled for.
#[inline]
pub fn has_avx512_vnni() -> bool {
    std::is_x86_feature_detected!("avx2")
        && std::is_x86_feature_detected!("avx512f")
        && std::is_x86_feature_detected!("avx512bw")
        && std::is_x86_feature_detected!("avx512vl")
        && std::is_x86_feature_detected!("avx512vnni")
}

/// Runs a kernel compiled with AVX2 and AVX-512 VNNI (on 256-bit vectors),
/// handing it [`Avx512Vnni`].
#[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl,avx512vnni")]
pub fn run_avx512_vnni<K: Kernel>(kernel: K) -> K::Output {
    kernel.run::<Avx512Vnni>()
}

/// The [`Mac`] of a type that only its run function (which needs the
/// type's features to be called) instantiates kernels with, so every
/// `unsafe` call below runs on a CPU that has them; `$tile` is its 4x2 tile.
macro_rules! vector_mac {
    ($ty:ident, $tile:ident, $wide:ident, $wide_windows:ident, $pair_pairs:literal) => {
        impl super::sealed::Sealed for $ty {}
        impl Mac for $ty {
            const QUADS: bool = true;
            const WIDE: bool = true;
            type Plan = Wide;

            #[inline(always)]
            fn plan_wide(plan: &mut Wide, weights: &[u8], depth: usize, channels: &[Channel], output: Output) -> bool {
                plan.lay_out(weights, depth, channels, output, $pair_pairs)
            }

            #[inline(always)]
            fn tile_wide(columns: &Columns, plan: &Wide, px0: &mut [i16], px1: &mut [i16]) {
                // SAFETY: as for `dot_2x2` below.
                unsafe { $wide(columns, plan, px0, px1) }
            }

            #[inline(always)]
            fn tile_wide_windows(windows: &Windows<'_>, pairs: usize, plan: &Wide, out: &mut [i16]) -> bool {
                // SAFETY: as for `dot_2x2` below.
                unsafe { $wide_windows(windows, pairs, plan, out) }
            }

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

            #[inline(always)]
            fn head_cells(
                lanes: &Lanes<'_>,
                input: &[i16],
                prior: &[i8],
                out: &mut [U5F3],
                decided: &impl Fn(usize) -> bool,
            ) -> usize {
                // SAFETY: as for `dot_2x2` above.
                unsafe { head_cells(lanes, input, prior, out, decided) }
            }
        }
    };
}

/// AVX2 with the 4x2 and wide tiles accumulating by AVX-VNNI. Only
/// [`run_vnni`] names it, so it only runs on a CPU that has both.
pub struct Vnni;
vector_mac!(Vnni, tile_4x2_vnni, tile_wide_vnni, tile_wide_windows_vnni, false);

/// AVX2 with the wide tile accumulating by AVX-512 VNNI on 512-bit vectors,
/// two reduction pairs of eight channels a vector ([`tile_wide_zmm`]), or
/// on 256-bit ones where the windows do not fit that (the CPUs with AVX-512
/// have no AVX-VNNI). Only [`run_avx512_vnni`] names it, so it only runs on
/// a CPU that has both.
pub struct Avx512Vnni;
vector_mac!(Avx512Vnni, tile_4x2, tile_wide_zmm, tile_wide_windows_zmm, true);

/// [`super::dot_2x2`], the 4x2 and the wide tile with AVX2. Only [`run`]
/// names it, so it only runs on a CPU that has AVX2.
pub struct Avx2;
vector_mac!(Avx2, tile_4x2, tile_wide, tile_wide_windows, false);

/// Output channels per group of the wide tile (the `i32` lanes of a 256-bit vector).
const LANES: usize = 8;

/// The most groups of [`LANES`] output channels, and the most weight words,
/// of any convolution of the spec: what a [`Wide`] plan has room for.
/// And the most words of the layout by pairs of reduction pairs
/// ([`Wide::pair_pairs`], the last pair's partner zero where the pairs are odd).
const MAX_GROUPS_AND_WORDS: (usize, usize, usize) = {
    let (mut groups, mut words, mut pair_words) = (0, 0, 0);
    let mut i = 0;
    while i < LAYER_COUNT {
        let l = &LAYERS[i];
        if matches!(l.kind, LayerKind::Conv) {
            let g = l.out_channels.div_ceil(LANES);
            let pairs = (l.weight_count() / l.out_channels).div_ceil(2);
            let w = g * LANES * pairs;
            let pw = g * 2 * LANES * pairs.div_ceil(2);
            if g > groups {
                groups = g;
            }
            if w > words {
                words = w;
            }
            if pw > pair_words {
                pair_words = pw;
            }
        }
        i += 1;
    }
    (groups, words, pair_words)
};
const MAX_GROUPS: usize = MAX_GROUPS_AND_WORDS.0;
const MAX_WORDS: usize = MAX_GROUPS_AND_WORDS.1;
const MAX_PAIR_WORDS: usize = MAX_GROUPS_AND_WORDS.2;

/// A convolution laid out for the wide tile ([`Wide::lay_out`]).
pub struct Wide {
    /// `words[(g · pairs + j) · 8 + lane]`: the weights of reduction indices
    /// `2j` (low half) and `2j + 1` (high half) of channel `8g + lane`.
    words: [i32; MAX_WORDS],
    /// Reduction index pairs (half the depth).
    pairs: usize,
    /// The same words two reduction pairs to a 512-bit vector, where the
    /// back end reads them ([`tile_wide_zmm`]):
    /// `pair_words[(g · pair_pairs + jj) · 16 + 2 lane + h]` is the word of
    /// pair `2 jj + h` of channel `8g + lane`, zero past the last pair.
    pair_words: [i32; MAX_PAIR_WORDS],
    /// Pairs of reduction pairs (`pairs` halved, rounded up); 0 where
    /// `pair_words` is not laid out.
    pair_pairs: usize,
    /// Groups of eight output channels.
    groups: usize,
    /// Per group, lane by lane: bias, multiplier, right shift, remainder mask.
    bias: [[i32; LANES]; MAX_GROUPS],
    multiplier: [[i32; LANES]; MAX_GROUPS],
    right: [[i32; LANES]; MAX_GROUPS],
    mask: [[i32; LANES]; MAX_GROUPS],
    output: Output,
}

impl super::Plan for Wide {
    fn new() -> Self {
        Self {
            words: [0; MAX_WORDS],
            pairs: 0,
            pair_words: [0; MAX_PAIR_WORDS],
            pair_pairs: 0,
            groups: 0,
            bias: [[0; LANES]; MAX_GROUPS],
            multiplier: [[0; LANES]; MAX_GROUPS],
            right: [[0; LANES]; MAX_GROUPS],
            mask: [[0; LANES]; MAX_GROUPS],
            output: Output::default(),
        }
    }
}

impl Wide {
    /// Lays out `channels.len()` rows of `depth` little-endian `i16`
    /// weights. False where the wide tile does not take the convolution:
    /// channels not in whole groups of eight, an odd depth, a depth past the
    /// columns, too few weight bytes, or a requantization the vector path
    /// does not do (see [`Quad::vectorizable`]: a left shift, a negative
    /// multiplier, a zero point or clamp outside `i16`). With `pair_pairs`
    /// the words are also laid out two pairs to a vector.
    fn lay_out(
        &mut self,
        weights: &[u8],
        depth: usize,
        channels: &[Channel],
        output: Output,
        pair_pairs: bool,
    ) -> bool {
        let (outs, pairs) = (channels.len(), depth / 2);
        let groups = outs / LANES;
        let in_i16 = |v: i32| (-(1 << 15)..1 << 15).contains(&v);
        let takes = outs > 0
            && outs.is_multiple_of(LANES)
            && depth.is_multiple_of(2)
            && depth <= HALVES / 2
            && groups <= MAX_GROUPS
            && outs * pairs <= MAX_WORDS
            && weights.len() >= outs * 2 * depth
            && [output.zero_point, output.min, output.max].into_iter().all(in_i16)
            && channels.iter().all(|c| {
                let (m, left, _, _) = c.requantizer.parts();
                m >= 0 && left == 0
            });
        if !takes {
            return false;
        }
        for ((co, ch), row) in channels.iter().enumerate().zip(weights.chunks_exact(2 * depth)) {
            let (g, lane) = (co / LANES, co % LANES);
            let (m, _, right, mask) = ch.requantizer.parts();
            self.bias[g][lane] = ch.bias;
            self.multiplier[g][lane] = m;
            self.right[g][lane] = right as i32;
            self.mask[g][lane] = mask;
            for (j, w) in row.chunks_exact(4).enumerate() {
                if let Some(word) = self.words.get_mut((g * pairs + j) * LANES + lane) {
                    *word = i32::from_le_bytes([w[0], w[1], w[2], w[3]]);
                }
            }
        }
        self.pairs = pairs;
        self.groups = groups;
        self.output = output;
        self.pair_pairs = 0;
        if pair_pairs && groups * 2 * LANES * pairs.div_ceil(2) <= MAX_PAIR_WORDS {
            self.lay_out_pair_pairs();
        }
        true
    }

    /// Fills [`Wide::pair_words`] from [`Wide::words`], a group's pair
    /// after pair, the odd last pair's partner zero.
    fn lay_out_pair_pairs(&mut self) {
        let (pairs, pair_pairs) = (self.pairs, self.pairs.div_ceil(2));
        let group_words = pair_pairs * 2 * LANES;
        let (words, pair_words) = (&self.words, &mut self.pair_words);
        for (g, group) in pair_words
            .chunks_exact_mut(group_words.max(1))
            .take(self.groups)
            .enumerate()
        {
            for (jj, vector) in group.chunks_exact_mut(2 * LANES).enumerate() {
                for (h, j) in [2 * jj, 2 * jj + 1].into_iter().enumerate() {
                    let pair = words.get((g * pairs + j) * LANES..(g * pairs + j + 1) * LANES);
                    for lane in 0..LANES {
                        if let Some(slot) = vector.get_mut(2 * lane + h) {
                            *slot = match pair {
                                Some(pair) if j < pairs => pair.get(lane).copied().unwrap_or(0),
                                _ => 0,
                            };
                        }
                    }
                }
            }
        }
        self.pair_pairs = pair_pairs;
    }
}

/// Adds reduction pairs `j0..j0 + count` to `acc` (`[pixel][group][chain]`)
/// for the `P` pixels whose columns start at `ps` (`[*const i16; P]`): pair
/// `j0 + h` of pixel `q` is the word at `ps[q]` plus `2 h` halves,
/// broadcast, times the plan's words of groups `first..first + G`, into
/// chain `h % C` (the last `count % C` pairs into chains `0..count % C`).
/// The caller makes sure that `2 · count` halves are readable at each
/// `ps[q]`, that `j0 + count <= plan.pairs`, and that `(first + G) · pairs
/// · 8 <= MAX_WORDS`: then every read below is inside its buffer.
macro_rules! accumulate_pairs {
    ($acc:ident, $plan:ident, $first:ident, $ps:expr, $j0:expr, $count:expr, $madd:expr) => {{
        let (ps, j0, count): ([*const i16; P], usize, usize) = ($ps, $j0, $count);
        let (words, pairs) = ($plan.words.as_ptr(), $plan.pairs);
        let mut step = |h: usize, c: usize| {
            // Indexed loops over the pixels, not iterators: measured 2-3 % faster
            // on the 16-channel layers.
            let mut x = [_mm256_setzero_si256(); P];
            for q in 0..P {
                // SAFETY: `h < count`: halves `2 h, 2 h + 1` are among the `2 · count`
                // readable at `ps[q]` (the caller's promise); unaligned reads.
                x[q] = unsafe { _mm256_set1_epi32(ps[q].add(2 * h).cast::<i32>().read_unaligned()) };
            }
            for g in 0..G {
                // SAFETY: `((first + g) · pairs + j0 + h + 1) · 8 <= (first + G) · pairs · 8
                // <= MAX_WORDS` (`j0 + h < pairs`, the caller's promise): eight
                // words inside `plan.words`.
                let w = unsafe { _mm256_loadu_si256(words.add((($first + g) * pairs + j0 + h) * LANES).cast()) };
                for q in 0..P {
                    $acc[q][g][c] = $madd($acc[q][g][c], w, x[q]);
                }
            }
        };
        let whole = count - count % C;
        for h in (0..whole).step_by(C) {
            for c in 0..C {
                step(h + c, c);
            }
        }
        // The last `count % C` pairs each into a chain of their own too.
        for h in whole..count {
            step(h, h - whole);
        }
    }};
}

/// [`Mac::tile_wide`] on a [`Wide`] plan: `G` groups of eight channels at
/// a time from group `first` on, `C` accumulators per group and pixel
/// (reduction pairs `j, j + C, …` in each), so that `2 · G · C` sums are
/// in flight; `$madd(acc, w, x)` adds the pairwise products of `w` and `x`
/// to `acc`. The column pairs are read as words, the weight words in
/// order; every index is below `pairs ≤ HALVES / 4` (checked in
/// [`Wide::lay_out`]) or below `groups · pairs · 8 ≤ MAX_WORDS`.
macro_rules! wide_groups_body {
    ($columns:ident, $plan:ident, $first:ident, $px:ident, $madd:expr) => {{
        let (columns, plan, first) = ($columns, $plan, $first);
        let (col0, col1) = columns.halves.split_at(HALVES / 2);
        if (first + G) * plan.pairs * LANES > MAX_WORDS {
            return;
        }
        const P: usize = 2;
        let mut acc = [[[_mm256_setzero_si256(); C]; G]; P];
        // Both columns hold `HALVES / 2 >= 2 · count` halves.
        let count = plan.pairs.min(HALVES / 4);
        accumulate_pairs!(acc, plan, first, [col0.as_ptr(), col1.as_ptr()], 0, count, $madd);
        store_groups(&acc, plan, first, $px);
    }};
}

/// [`wide_groups_body`] for the `P` pixels from pixel pair `i` of a row's
/// interior on, reading their columns in place: per run of a window (its
/// start moved on by `2 i · pixel_step`), pixel `q`'s values at `at + q ·
/// pixel_step..` (`run` of them), reduction pairs from `k / 2` on. Only
/// [`window_checks`] having passed on `windows` and [`super::Windows::fit_for`]
/// on every pair of the row make the reads below sound.
macro_rules! wide_windows_body {
    ($windows:ident, $i:ident, $plan:ident, $first:ident, $px:ident, $madd:expr) => {{
        let (windows, i, plan, first) = ($windows, $i, $plan, $first);
        if (first + G) * plan.pairs * LANES > MAX_WORDS {
            return;
        }
        let mut acc = [[[_mm256_setzero_si256(); C]; G]; P];
        for (src, w) in windows.iter() {
            let start = w.start + 2 * i * w.pixel_step;
            for r in 0..w.rows {
                for t in 0..w.taps {
                    let at = start + r * w.row_stride + t * w.tap_stride;
                    let j0 = ((r * w.taps + t) * w.k_stride + w.k_offset) / 2;
                    let ps: [*const i16; P] =
                        core::array::from_fn(|q| src.as_ptr().wrapping_add(at + q * w.pixel_step));
                    // The last pixel's `at + (P − 1) · pixel_step + run <= source_end +
                    // 2 (pairs − 1) · pixel_step <= src.len()` (`fit_for`, pixel pair
                    // `i + P / 2 − 1` being one of the row's): every run is inside
                    // `src`; `j0 + run / 2 <= reduction_end / 2 <= pairs` (`window_checks`).
                    accumulate_pairs!(acc, plan, first, ps, j0, w.run / 2, $madd);
                }
            }
        }
        store_groups(&acc, plan, first, $px);
    }};
}

/// Whether the wide tile reads `windows` in place for `plan`: every run,
/// stride and offset even (a reduction pair never straddles two runs),
/// every run non-empty, every reduction index below the plan's depth.
fn window_checks(windows: &Windows<'_>, plan: &Wide) -> bool {
    let even = |w: &super::Window| {
        (w.run | w.k_stride | w.k_offset | w.pixel_step | w.row_stride | w.tap_stride).is_multiple_of(2)
    };
    windows
        .iter()
        .all(|(_, w)| even(w) && w.run > 0 && w.reduction_end() <= 2 * plan.pairs)
}

/// The end of the 256-bit tile: per pixel and group, the accumulators
/// summed, requantized and stored ([`store_group`]).
#[target_feature(enable = "avx2")]
#[inline]
fn store_groups<const G: usize, const C: usize, const P: usize>(
    acc: &[[[__m256i; C]; G]; P],
    plan: &Wide,
    first: usize,
    px: [&mut [i16]; P],
) {
    for (pixel, out) in acc.iter().zip(px) {
        for (g, sums) in pixel.iter().enumerate() {
            let sum = sums.iter().fold(_mm256_setzero_si256(), |s, &a| _mm256_add_epi32(s, a));
            store_group(sum, plan, first + g, out);
        }
    }
}

/// Group `g`'s eight sums of one pixel requantized ([`requantize_group`])
/// and stored as eight `i16`s at the group's place in `out`.
#[target_feature(enable = "avx2")]
#[inline]
fn store_group(sum: __m256i, plan: &Wide, g: usize, out: &mut [i16]) {
    let v = requantize_group(sum, plan, g);
    let at = g * LANES;
    if let Some(dst) = out.get_mut(at..at + LANES) {
        // SAFETY: `dst` holds the 8 values written.
        unsafe { _mm_storeu_si128(dst.as_mut_ptr().cast(), v) };
    }
}

/// One pixel pair through `$f`, the plan's groups of eight channels four,
/// two and one at a time: `$f::<G, C $(, P)?>($($arg,)* first, [px0, px1])`
/// with `C` the accumulators given for each `G`.
macro_rules! by_group_blocks {
    ($plan:ident, $px0:ident, $px1:ident, [$c4:literal, $c2:literal, $c1:literal], $f:ident $(, $p:literal)?; $($arg:expr),*) => {{
        let mut first = 0;
        while first < $plan.groups.min(MAX_GROUPS) {
            let left = $plan.groups - first;
            let px = [&mut *$px0, &mut *$px1];
            first += if left >= 4 {
                $f::<4, $c4 $(, $p)?>($($arg,)* first, px);
                4
            } else if left >= 2 {
                $f::<2, $c2 $(, $p)?>($($arg,)* first, px);
                2
            } else {
                $f::<1, $c1 $(, $p)?>($($arg,)* first, px);
                1
            };
        }
    }};
}

/// Defines the wide tile of one back end: `$tile` runs its groups of eight
/// channels four, two and one at a time (`$groups::<G, C>`, with `C` the
/// accumulators per group and pixel given for each `G`), `$madd` its
/// multiply-accumulate. With 16 vector registers (AVX2, AVX-VNNI) eight
/// accumulators in flight; with AVX-512's 32, sixteen: measured on the
/// shipped model, 5 to 15 % less time for the layers of 16 and 32 channels.
macro_rules! wide_tile {
    (
        $tile:ident,
        $groups:ident,
        $windows:ident,
        $window_groups:ident,
        $features:literal,
        [$c4:literal, $c2:literal, $c1:literal, $q1:literal, $q2:literal],
        $madd:expr
    ) => {
        #[target_feature(enable = $features)]
        #[inline]
        fn $groups<const G: usize, const C: usize>(columns: &Columns, plan: &Wide, first: usize, px: [&mut [i16]; 2]) {
            wide_groups_body!(columns, plan, first, px, $madd)
        }

        #[target_feature(enable = $features)]
        #[inline]
        fn $window_groups<const G: usize, const C: usize, const P: usize>(
            windows: &Windows<'_>,
            i: usize,
            plan: &Wide,
            first: usize,
            px: [&mut [i16]; P],
        ) {
            wide_windows_body!(windows, i, plan, first, px, $madd)
        }

        /// [`Mac::tile_wide_windows`]: the row's pixel pairs one after the
        /// other, each as the tile below, reading the windows.
        #[target_feature(enable = $features)]
        #[inline]
        fn $windows(windows: &Windows<'_>, pixel_pairs: usize, plan: &Wide, out: &mut [i16]) -> bool {
            let outs = plan.groups * LANES;
            if outs == 0
                || out.len() < 2 * pixel_pairs * outs
                || !windows.fit_for(pixel_pairs)
                || !window_checks(windows, plan)
            {
                return false;
            }
            // One or two groups of eight channels: four pixels at a time
            // share each weight load (measured: 0.82× the time of two pairs
            // for the 8-channel layers at 64×64, about 0.9× for the 16-channel ones).
            let mut done = 0;
            macro_rules! four_pixels {
                ($g:literal, $c:literal) => {
                    for (n, four) in out
                        .chunks_exact_mut(4 * outs)
                        .take(pixel_pairs / 2)
                        .enumerate()
                    {
                        let (a, rest) = four.split_at_mut(outs);
                        let (b, rest) = rest.split_at_mut(outs);
                        let (c, d) = rest.split_at_mut(outs);
                        $window_groups::<$g, $c, 4>(windows, 2 * n, plan, 0, [a, b, c, d]);
                        done = 2 * n + 2;
                    }
                };
            }
            match plan.groups {
                1 => four_pixels!(1, $q1),
                2 => four_pixels!(2, $q2),
                _ => {}
            }
            let rest = out.get_mut(done * 2 * outs..).unwrap_or(&mut []);
            for (n, two) in rest
                .chunks_exact_mut(2 * outs)
                .take(pixel_pairs - done)
                .enumerate()
            {
                let (px0, px1) = two.split_at_mut(outs);
                by_group_blocks!(plan, px0, px1, [$c4, $c2, $c1], $window_groups, 2; windows, done + n, plan);
            }
            true
        }

        /// [`Mac::tile_wide`] (see the module's documentation).
        #[target_feature(enable = $features)]
        #[inline]
        fn $tile(columns: &Columns, plan: &Wide, px0: &mut [i16], px1: &mut [i16]) {
            by_group_blocks!(plan, px0, px1, [$c4, $c2, $c1], $groups; columns, plan);
        }
    };
}

wide_tile!(
    tile_wide,
    wide_groups,
    tile_wide_windows,
    wide_window_groups,
    "avx2",
    [1, 2, 4, 2, 1],
    |a, w, x| _mm256_add_epi32(a, _mm256_madd_epi16(w, x))
);
wide_tile!(
    tile_wide_vnni,
    wide_groups_vnni,
    tile_wide_windows_vnni,
    wide_window_groups_vnni,
    "avx2,avxvnni",
    [1, 2, 4, 2, 1],
    |a, w, x| _mm256_dpwssd_avx_epi32(a, w, x)
);
wide_tile!(
    tile_wide_avx512_vnni,
    wide_groups_avx512_vnni,
    tile_wide_windows_avx512_vnni,
    wide_window_groups_avx512_vnni,
    "avx2,avx512f,avx512bw,avx512vl,avx512vnni",
    [2, 4, 8, 4, 2],
    |a, w, x| _mm256_dpwssd_epi32(a, w, x)
);

/// Adds reduction pairs `j0..j0 + count` (`j0` even) to `acc`
/// (`[pixel][group][chain]`, 512-bit) two pairs a vector: pairs `j0 + 2h`
/// and `j0 + 2h + 1` of pixel `q`, the four halves at `ps[q]` plus `4 h`
/// broadcast as one 64-bit word, times the plan's [`Wide::pair_words`] of
/// groups `first..first + G`, into chain `h % C`; an odd last pair alone,
/// its partner's lanes zero (only the gathered columns' last pair, whose
/// partner's weights are the plan's zero padding too). Lane `2 l + h` of a group's sum then holds
/// channel `l`'s pairs of parity `h`. The caller makes sure that `2 ·
/// count` halves are readable at each `ps[q]`, that `j0 + count <=
/// plan.pairs`, and that `(first + G) · pair_pairs · 16 <= MAX_PAIR_WORDS`.
macro_rules! accumulate_pair_pairs {
    ($acc:ident, $plan:ident, $first:ident, $ps:expr, $j0:expr, $count:expr) => {{
        let (ps, j0, count): ([*const i16; P], usize, usize) = ($ps, $j0, $count);
        let (words, pair_pairs) = ($plan.pair_words.as_ptr(), $plan.pair_pairs);
        let mut step = |h: usize, c: usize, x: [__m512i; P]| {
            for g in 0..G {
                // SAFETY: `j0 / 2 + h < pair_pairs` (`j0 + 2h < j0 + count <= pairs`), so
                // `((first + g) · pair_pairs + j0 / 2 + h + 1) · 16 <= (first + G) ·
                // pair_pairs · 16 <= MAX_PAIR_WORDS` (the caller's promise): sixteen
                // words inside `plan.pair_words`.
                let w = unsafe {
                    _mm512_loadu_si512(words.add((($first + g) * pair_pairs + j0 / 2 + h) * 2 * LANES).cast())
                };
                for q in 0..P {
                    $acc[q][g][c] = _mm512_dpwssd_epi32($acc[q][g][c], w, x[q]);
                }
            }
        };
        let (both, odd) = (count / 2, count % 2);
        let both_pairs = |h: usize| -> [__m512i; P] {
            // SAFETY: `2h + 1 < count`: halves `4h..4h + 4` are among the `2 · count`
            // readable at `ps[q]` (the caller's promise); unaligned reads.
            core::array::from_fn(|q| unsafe { _mm512_set1_epi64(ps[q].add(4 * h).cast::<i64>().read_unaligned()) })
        };
        let whole = both - both % C;
        for h in (0..whole).step_by(C) {
            for c in 0..C {
                step(h + c, c, both_pairs(h + c));
            }
        }
        for h in whole..both {
            step(h, h - whole, both_pairs(h));
        }
        if odd == 1 {
            // SAFETY: `2 · both + 1 == count`: halves `4 · both..4 · both + 2` are
            // readable at `ps[q]` (the caller's promise); the odd lanes get zero.
            let last: [__m512i; P] = core::array::from_fn(|q| unsafe {
                _mm512_maskz_set1_epi32(0x5555, ps[q].add(4 * both).cast::<i32>().read_unaligned())
            });
            step(both, 0, last);
        }
    }};
}

/// The end of the 512-bit tile: per pixel and group, the chains summed,
/// each channel's two lanes added ([`accumulate_pair_pairs`]), then
/// requantized and stored ([`store_group`]).
#[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
fn store_pair_pair_groups<const G: usize, const C: usize, const P: usize>(
    acc: &[[[__m512i; C]; G]; P],
    plan: &Wide,
    first: usize,
    px: [&mut [i16]; P],
) {
    for (pixel, out) in acc.iter().zip(px) {
        for (g, chains) in pixel.iter().enumerate() {
            let lanes = chains
                .iter()
                .fold(_mm512_setzero_si512(), |s, &a| _mm512_add_epi32(s, a));
            // Lane 2l + 1 onto lane 2l, then the low word of each 64-bit lane.
            let sum = _mm512_cvtepi64_epi32(_mm512_add_epi32(lanes, _mm512_srli_epi64::<32>(lanes)));
            store_group(sum, plan, first + g, out);
        }
    }
}

/// [`wide_groups_body`] on 512-bit vectors (two reduction pairs each).
#[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
fn wide_groups_zmm<const G: usize, const C: usize>(columns: &Columns, plan: &Wide, first: usize, px: [&mut [i16]; 2]) {
    let (col0, col1) = columns.halves.split_at(HALVES / 2);
    if (first + G) * plan.pair_pairs * 2 * LANES > MAX_PAIR_WORDS {
        return;
    }
    const P: usize = 2;
    let mut acc = [[[_mm512_setzero_si512(); C]; G]; P];
    // Both columns hold `HALVES / 2 >= 2 · count` halves.
    let count = plan.pairs.min(HALVES / 4);
    accumulate_pair_pairs!(acc, plan, first, [col0.as_ptr(), col1.as_ptr()], 0, count);
    store_pair_pair_groups(&acc, plan, first, px);
}

/// [`wide_windows_body`] on 512-bit vectors (two reduction pairs each):
/// only where [`pair_pair_window_checks`] passed too.
#[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
fn wide_window_groups_zmm<const G: usize, const C: usize, const P: usize>(
    windows: &Windows<'_>,
    i: usize,
    plan: &Wide,
    first: usize,
    px: [&mut [i16]; P],
) {
    if (first + G) * plan.pair_pairs * 2 * LANES > MAX_PAIR_WORDS {
        return;
    }
    let mut acc = [[[_mm512_setzero_si512(); C]; G]; P];
    for (src, w) in windows.iter() {
        let start = w.start + 2 * i * w.pixel_step;
        for r in 0..w.rows {
            for t in 0..w.taps {
                let at = start + r * w.row_stride + t * w.tap_stride;
                let j0 = ((r * w.taps + t) * w.k_stride + w.k_offset) / 2;
                let ps: [*const i16; P] = core::array::from_fn(|q| src.as_ptr().wrapping_add(at + q * w.pixel_step));
                // As in `wide_windows_body`: every run is inside `src`, `j0 + run / 2
                // <= pairs`; `j0` is even (`pair_pair_window_checks`).
                accumulate_pair_pairs!(acc, plan, first, ps, j0, w.run / 2);
            }
        }
    }
    store_pair_pair_groups(&acc, plan, first, px);
}

/// Whether the 512-bit tile reads `windows`: [`window_checks`], and
/// every run's first reduction pair even and its pairs even in number, so
/// that a run's pairs are whole vectors of [`Wide::pair_words`] (every run
/// of the spec's convolutions is: their channels come in fours).
fn pair_pair_window_checks(windows: &Windows<'_>, plan: &Wide) -> bool {
    plan.pair_pairs > 0
        && window_checks(windows, plan)
        && windows
            .iter()
            .all(|(_, w)| (w.k_stride | w.k_offset | w.run).is_multiple_of(4))
}

/// [`Mac::tile_wide_windows`] of [`Avx512Vnni`]: on 512-bit vectors where
/// [`pair_pair_window_checks`] passes, else on 256-bit ones.
#[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
fn tile_wide_windows_zmm(windows: &Windows<'_>, pixel_pairs: usize, plan: &Wide, out: &mut [i16]) -> bool {
    let outs = plan.groups * LANES;
    if !pair_pair_window_checks(windows, plan) {
        return tile_wide_windows_avx512_vnni(windows, pixel_pairs, plan, out);
    }
    if outs == 0 || out.len() < 2 * pixel_pairs * outs || !windows.fit_for(pixel_pairs) {
        return false;
    }
    // One or two groups of eight channels: four pixels at a time share
    // each weight load, as on 256-bit vectors.
    let mut done = 0;
    macro_rules! four_pixels {
        ($g:literal, $c:literal) => {
            for (n, four) in out.chunks_exact_mut(4 * outs).take(pixel_pairs / 2).enumerate() {
                let (a, rest) = four.split_at_mut(outs);
                let (b, rest) = rest.split_at_mut(outs);
                let (c, d) = rest.split_at_mut(outs);
                wide_window_groups_zmm::<$g, $c, 4>(windows, 2 * n, plan, 0, [a, b, c, d]);
                done = 2 * n + 2;
            }
        };
    }
    match plan.groups {
        1 => four_pixels!(1, 4),
        2 => four_pixels!(2, 2),
        _ => {}
    }
    let rest = out.get_mut(done * 2 * outs..).unwrap_or(&mut []);
    for (n, two) in rest.chunks_exact_mut(2 * outs).take(pixel_pairs - done).enumerate() {
        let (px0, px1) = two.split_at_mut(outs);
        by_group_blocks!(plan, px0, px1, [2, 4, 8], wide_window_groups_zmm, 2; windows, done + n, plan);
    }
    true
}

/// [`Mac::tile_wide`] of [`Avx512Vnni`]: on 512-bit vectors where the plan
/// holds [`Wide::pair_words`], else on 256-bit ones.
#[target_feature(enable = "avx2,avx512f,avx512bw,avx512vl,avx512vnni")]
#[inline]
fn tile_wide_zmm(columns: &Columns, plan: &Wide, px0: &mut [i16], px1: &mut [i16]) {
    if plan.pair_pairs == 0 {
        return tile_wide_avx512_vnni(columns, plan, px0, px1);
    }
    by_group_blocks!(plan, px0, px1, [2, 4, 8], wide_groups_zmm; columns, plan);
}

/// Eight channels' sums of one pixel plus bias, requantized as
/// [`Quad::requantize`] does (by [`to_lanes`]): eight `i16`s.
#[target_feature(enable = "avx2")]
#[inline]
fn requantize_group(sums: __m256i, plan: &Wide, g: usize) -> __m128i {
    let g = g.min(MAX_GROUPS - 1);
    // SAFETY: each array holds the 8 lanes read.
    let load = |v: &[i32; LANES]| unsafe { _mm256_loadu_si256(v.as_ptr().cast()) };
    let x = _mm256_add_epi32(sums, load(&plan.bias[g]));
    let o = plan.output;
    let v = to_lanes_vector(
        x,
        load(&plan.multiplier[g]),
        load(&plan.right[g]),
        load(&plan.mask[g]),
        o.zero_point,
        [o.min, o.max],
    );
    // Clamped inside i16: the saturating pack keeps every value; lanes
    // 0..4 and 4..8 sit in the two 64-bit words 0 and 2.
    let packed = _mm256_permute4x64_epi64::<0b1000>(_mm256_packs_epi32(v, v));
    _mm256_castsi256_si128(packed)
}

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
                    let v = super::portable::weight(w, k);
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
    clamp: [i32; 2],
) -> [i32; 8] {
    let out = to_lanes_vector(x, multiplier, right, mask, zero_point, clamp);
    let mut v = [0i32; 8];
    // SAFETY: `v` has room for the 8 lanes.
    unsafe { _mm256_storeu_si256(v.as_mut_ptr().cast(), out) };
    v
}

/// [`to_lanes`], the result left in a vector.
#[target_feature(enable = "avx2")]
#[inline]
fn to_lanes_vector(
    x: __m256i,
    multiplier: __m256i,
    right: __m256i,
    mask: __m256i,
    zero_point: i32,
    [min, max]: [i32; 2],
) -> __m256i {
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
    _mm256_min_epi32(_mm256_max_epi32(out, _mm256_set1_epi32(min)), _mm256_set1_epi32(max))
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
    super::portable::accumulate_2x2(&mut acc, columns, w0, w1, k..depth);
    acc
}

/// The head's cells a group: the `i32` lanes of a 256-bit vector.
const CELLS_PER_GROUP: usize = 8;

/// [`Mac::head_cells`] with AVX2: eight cells at a time, one per lane,
/// each bin of all eight computed step by step as the scalar loop of
/// [`crate::ops::cdf_head`] computes it for one:
/// - the cells' 8 channels transposed once (four `vpgatherdd`: word `k` of
///   every cell), then per bin four `vpmaddwd` against the bin's broadcast
///   weight words, the bias and the prior offset added (broadcast where the
///   eight share a prior row, else gathered by each cell's): `Lanes` is
///   only made where these sums stay below `2^30`, so no addition saturates;
/// - [`crate::quant::Doubled::apply`] on 64-bit even and odd lanes;
/// - the table at the fine index ([`interpolated_lanes`]);
/// - the running maximum, the score, the best step (ties to the earlier).
///
/// The scalar loop stops a cell once no later step can beat its best; the
/// group stops once every lane has, and the steps its early lanes go on
/// computing cannot move their best (a later step `k'` scores at most
/// `λ · T − c_k <= best`), nor the tie margin's lean, which reads the
/// scores up to the best step only. Groups no lane of which is decided
/// are skipped. Returns the cells done: the whole groups.
#[target_feature(enable = "avx2")]
fn head_cells(
    lanes: &Lanes<'_>,
    input: &[i16],
    prior: &[i8],
    out: &mut [U5F3],
    decided: &impl Fn(usize) -> bool,
) -> usize {
    let cells = out.len().min(input.len() / 8);
    if lanes.offsets.is_some() && prior.len() < cells {
        return 0;
    }
    let groups = cells / CELLS_PER_GROUP;
    let lean = lanes.tie_margin != crate::ops::cdf_head::TieMargin::NONE;
    let ceiling = lanes.tradeoff.wrapping_mul(BINS as i32);
    let word_of_cell = _mm256_setr_epi32(0, 4, 8, 12, 16, 20, 24, 28);
    for (g, (outs, pixels)) in out
        .chunks_exact_mut(CELLS_PER_GROUP)
        .zip(input.chunks_exact(8 * CELLS_PER_GROUP))
        .take(groups)
        .enumerate()
    {
        let first = g * CELLS_PER_GROUP;
        let open: [bool; CELLS_PER_GROUP] = core::array::from_fn(|i| decided(first + i));
        if !open.contains(&true) {
            outs.fill(U5F3::ZERO);
            continue;
        }
        // Lanes already done (undecided cells) count as stopped.
        let undecided = _mm256_setr_epi32(
            -(!open[0] as i32),
            -(!open[1] as i32),
            -(!open[2] as i32),
            -(!open[3] as i32),
            -(!open[4] as i32),
            -(!open[5] as i32),
            -(!open[6] as i32),
            -(!open[7] as i32),
        );
        // SAFETY: `pixels` holds 64 values, 32 words; word `4 i + k` (k < 4,
        // i < 8) is at most word 31.
        let x: [__m256i; 4] = core::array::from_fn(|k| unsafe {
            _mm256_i32gather_epi32::<4>(pixels.as_ptr().cast::<i32>().add(k), word_of_cell)
        });
        // Each cell's prior row; where the eight share one (most groups),
        // its offsets are broadcast, not gathered.
        let row: [usize; CELLS_PER_GROUP] = match &lanes.offsets {
            Some(_) => core::array::from_fn(|i| lanes.offsets_row(prior.get(first + i).copied().unwrap_or(0))),
            None => [crate::geometry::T; CELLS_PER_GROUP],
        };
        let shared_row = row.iter().all(|&r| r == row[0]).then_some(row[0] * BINS);
        let rows = _mm256_setr_epi32(
            (row[0] * BINS) as i32,
            (row[1] * BINS) as i32,
            (row[2] * BINS) as i32,
            (row[3] * BINS) as i32,
            (row[4] * BINS) as i32,
            (row[5] * BINS) as i32,
            (row[6] * BINS) as i32,
            (row[7] * BINS) as i32,
        );
        let (mut c, mut best, mut best_k) = (_mm256_setzero_si256(), _mm256_setzero_si256(), _mm256_setzero_si256());
        let mut scores = [[0i32; CELLS_PER_GROUP]; BINS + 1];
        for j in 0..BINS {
            let mut acc = _mm256_set1_epi32(lanes.bias[j]);
            for (xk, &w) in x.iter().zip(&lanes.weights[j]) {
                acc = _mm256_add_epi32(acc, _mm256_madd_epi16(*xk, _mm256_set1_epi32(w as i32)));
            }
            if let Some(offsets) = &lanes.offsets {
                let off = match shared_row {
                    Some(r) => _mm256_set1_epi32(offsets.get(r + j).copied().unwrap_or(0)),
                    // SAFETY: each row index is at most `T · BINS` and `j < BINS`:
                    // inside the `(T + 1) · BINS` offsets.
                    None => unsafe {
                        _mm256_i32gather_epi32::<4>(
                            offsets.as_ptr(),
                            _mm256_add_epi32(rows, _mm256_set1_epi32(j as i32)),
                        )
                    },
                };
                acc = _mm256_add_epi32(acc, off);
            }
            let scaled = doubled_lanes(_mm256_slli_epi32::<1>(acc), lanes.requant[j]);
            let fine = _mm256_add_epi32(scaled, _mm256_set1_epi32(lanes.fine_zero));
            c = _mm256_max_epi32(c, interpolated_lanes(lanes.table, fine));
            let k = j as i32 + 1;
            let score = _mm256_sub_epi32(_mm256_set1_epi32(lanes.tradeoff.wrapping_mul(k)), c);
            if lean {
                // SAFETY: `scores[j + 1]` has room for the 8 lanes.
                unsafe { _mm256_storeu_si256(scores[j + 1].as_mut_ptr().cast(), score) };
            }
            let better = _mm256_cmpgt_epi32(score, best);
            best = _mm256_max_epi32(best, score);
            best_k = _mm256_blendv_epi8(best_k, _mm256_set1_epi32(k), better);
            // A lane goes on while `λ · T − c > best`.
            let going = _mm256_andnot_si256(
                undecided,
                _mm256_cmpgt_epi32(_mm256_sub_epi32(_mm256_set1_epi32(ceiling), c), best),
            );
            if _mm256_testz_si256(going, going) == 1 {
                break;
            }
        }
        let chosen = if lean {
            lean_lanes(&scores, best, best_k, lanes.tie_margin)
        } else {
            best_k
        };
        let mut steps = [0i32; CELLS_PER_GROUP];
        // SAFETY: `steps` has room for the 8 lanes.
        unsafe { _mm256_storeu_si256(steps.as_mut_ptr().cast(), chosen) };
        for ((o, &k), &open) in outs.iter_mut().zip(&steps).zip(&open) {
            *o = if open { step_bits(k as usize) } else { U5F3::ZERO };
        }
    }
    groups * CELLS_PER_GROUP
}

/// The interpolated `Q24` table's probability at eight fine indices (the
/// table index times `2^8` plus the weight), as the head's scalar
/// `probability` reads it: the index clamped to `0..=2^8 (len − 1)`, then
/// `e[i] + ((e[i + 1] − e[i]) · w + 128) >> 8` in `u32`. The entry and the
/// next come in one 64-bit read, `i` kept below `len − 1`: at the top end
/// `i = len − 2` with weight 256 gives `e[len − 1]` exactly (`(e[len − 1]
/// − e[len − 2]) · 256 + 128 < 2^32` for entries below `2^24`, as every
/// table the op takes has). A table of fewer than two entries reads as 0.
#[target_feature(enable = "avx2")]
#[inline]
pub(super) fn interpolated_lanes(table: &[u8], fine: __m256i) -> __m256i {
    let entries = table.len() / 4;
    if !(2..=1 << 20).contains(&entries) {
        return _mm256_setzero_si256();
    }
    let last = entries as i32 - 1;
    let fine = _mm256_min_epi32(
        _mm256_max_epi32(fine, _mm256_setzero_si256()),
        _mm256_set1_epi32(last << 8),
    );
    let at = _mm256_min_epi32(_mm256_srli_epi32::<8>(fine), _mm256_set1_epi32(last - 1));
    let weight = _mm256_sub_epi32(fine, _mm256_slli_epi32::<8>(at));
    let base = table.as_ptr().cast::<i64>();
    // SAFETY: `0 <= at <= last − 1`: each 8-byte read ends at byte `4 (last
    // + 1) = 4 · entries` at most, inside the table.
    let (first4, last4) = unsafe {
        (
            _mm256_i32gather_epi64::<4>(base, _mm256_castsi256_si128(at)),
            _mm256_i32gather_epi64::<4>(base, _mm256_extracti128_si256::<1>(at)),
        )
    };
    // `[e0 n0 e1 n1 | e2 n2 e3 n3]`, `[e4 n4 … | …]`: the entries and the
    // next ones, each in lane order.
    let split = |pick: __m256| _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_castps_si256(pick));
    let (a, b) = (_mm256_castsi256_ps(first4), _mm256_castsi256_ps(last4));
    let low = split(_mm256_shuffle_ps::<0b10_00_10_00>(a, b));
    let high = split(_mm256_shuffle_ps::<0b11_01_11_01>(a, b));
    let step = _mm256_srli_epi32::<8>(_mm256_add_epi32(
        _mm256_mullo_epi32(_mm256_sub_epi32(high, low), weight),
        _mm256_set1_epi32(128),
    ));
    _mm256_add_epi32(low, step)
}

/// [`crate::ops::cdf_head::lean_early`] on eight lanes: per lane the first step `k <= b` (`b`
/// the lane's best step, `best` its score) whose score is at least `best −
/// δ − δ_s · (b − k)`, found from the last step any lane's `b` reaches
/// down to 0, keeping the latest that holds (`b` itself always does).
#[target_feature(enable = "avx2")]
#[inline]
fn lean_lanes(
    scores: &[[i32; CELLS_PER_GROUP]; BINS + 1],
    best: __m256i,
    best_k: __m256i,
    margin: crate::ops::cdf_head::TieMargin,
) -> __m256i {
    let mut reach = [0i32; CELLS_PER_GROUP];
    // SAFETY: `reach` has room for the 8 lanes.
    unsafe { _mm256_storeu_si256(reach.as_mut_ptr().cast(), best_k) };
    let top = reach.iter().copied().max().unwrap_or(0).clamp(0, BINS as i32) as usize;
    let floor = _mm256_sub_epi32(best, _mm256_set1_epi32(margin.base));
    let per_step = _mm256_set1_epi32(margin.per_step);
    let mut chosen = best_k;
    for (k, row) in scores.iter().enumerate().take(top + 1).rev() {
        let k_vec = _mm256_set1_epi32(k as i32);
        // SAFETY: `row` holds the 8 lanes read.
        let score = unsafe { _mm256_loadu_si256(row.as_ptr().cast()) };
        let least = _mm256_sub_epi32(floor, _mm256_mullo_epi32(per_step, _mm256_sub_epi32(best_k, k_vec)));
        // `k <= b` and `score >= least`: neither `k > b` nor `least > score`.
        let fails = _mm256_or_si256(_mm256_cmpgt_epi32(k_vec, best_k), _mm256_cmpgt_epi32(least, score));
        chosen = _mm256_blendv_epi8(k_vec, chosen, fails);
    }
    chosen
}

/// [`crate::quant::Doubled::apply`] on eight lanes of doubled accumulations
/// with one requantizer's `(multiplier, half, negative, right)`: the
/// product's high word from 64-bit even and odd lanes, then the rounding
/// shift, wrapping as the scalar one.
#[target_feature(enable = "avx2")]
#[inline]
fn doubled_lanes(doubled: __m256i, (multiplier, half, negative, right): (i32, i32, i32, u32)) -> __m256i {
    let m = _mm256_set1_epi32(multiplier);
    let round = _mm256_set1_epi64x(1 << 31);
    let even = _mm256_srli_epi64::<32>(_mm256_add_epi64(_mm256_mul_epi32(doubled, m), round));
    let odd = _mm256_add_epi64(_mm256_mul_epi32(_mm256_srli_epi64::<32>(doubled), m), round);
    let high = _mm256_blend_epi32::<0b1010_1010>(even, odd);
    let t = _mm256_add_epi32(
        _mm256_add_epi32(high, _mm256_set1_epi32(half)),
        _mm256_and_si256(_mm256_srai_epi32::<31>(high), _mm256_set1_epi32(negative)),
    );
    _mm256_sra_epi32(t, _mm_cvtsi32_si128(right.min(31) as i32))
}
