//! The Cortex-M back end (`thumbv7em`, the DSP extension): `SMLAD` on
//! pairs of `i16`, in `asm!` because stable Rust has no `__smlad`.

use super::{Columns, Pair, Window, GROUP};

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

/// [`super::dot8_words`]: four `SMLAD`s, one a word, each its own block so
/// that the compiler loads the words as it schedules them.
#[inline(always)]
pub fn dot8_words(x: &[u32; 4], w: &[u32; 4], acc: i32) -> i32 {
    let smlad = |acc: i32, x: u32, w: u32| -> i32 {
        let mut acc = acc;
        // SAFETY: one instruction on three registers: no memory, no stack
        // (`SMLAD` may set the sticky Q flag, which nothing reads; the
        // flags are not declared preserved).
        unsafe {
            core::arch::asm!(
                "smlad {a}, {x}, {w}, {a}",
                a = inout(reg) acc,
                x = in(reg) x,
                w = in(reg) w,
                options(pure, nomem, nostack),
            );
        }
        acc
    };
    let acc = smlad(acc, x[0], w[0]);
    let acc = smlad(acc, x[1], w[1]);
    let acc = smlad(acc, x[2], w[2]);
    smlad(acc, x[3], w[3])
}

/// [`super::copy_run`] in assembly: 5 instructions per four values.
#[inline(always)]
pub fn copy_run(dst: &mut [i16], src: &[i16]) {
    let groups = (src.len() / GROUP).min((dst.len() + GROUP) / (2 * GROUP));
    if groups == 0 || !(dst.as_ptr() as usize).is_multiple_of(4) {
        return super::portable::copy_run_portable(dst, src);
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

/// One group of an unrolled tile once both pixels' words are loaded
/// (`{x0}, {x1}` pixel 0's, `{y0}, {y1}` pixel 1's): channel 0's two weight
/// words (`{w}`, which advances 8 bytes), four `SMLAD`s, channel 1's (at
/// `{second}` bytes on), four more.
macro_rules! both_channels {
    () => {
        concat!(
            "ldrd {t0}, {t1}, [{w}], #8\n",
            "smlad {a00}, {t0}, {x0}, {a00}\n",
            "smlad {a00}, {t1}, {x1}, {a00}\n",
            "smlad {a01}, {t0}, {y0}, {a01}\n",
            "smlad {a01}, {t1}, {y1}, {a01}\n",
            "ldrd {t0}, {t1}, [{w}, #{second}]\n",
            "smlad {a10}, {t0}, {x0}, {a10}\n",
            "smlad {a10}, {t1}, {x1}, {a10}\n",
            "smlad {a11}, {t0}, {y0}, {a11}\n",
            "smlad {a11}, {t1}, {y1}, {a11}\n",
        )
    };
}

/// The tile of [`dot_2x2`] unrolled for one reduction depth of the spec:
/// `depth / 4` groups one after another (`.rept`), no loop counter, so the
/// register it frees holds pixel 1's two words, which the loop of
/// [`tile_loop`] loads twice: 12 instructions a group (four `LDRD`s, eight
/// `SMLAD`s) against 13 and a quarter of a loop branch. Channel 1's
/// weights are read at a constant offset past channel 0's (`2 · depth`
/// bytes: the rows are adjacent in the blob), so one pointer walks both.
/// Inlined where the convolution's row calls it (48 bytes of code a group:
/// 14 KiB for the spec's five depths at each call site; measured, inlining
/// saves 0.8 M instructions a map, 1.4 %, the accumulators' trip through
/// memory on every call, for 31 KB of flash).
macro_rules! unrolled {
    ($name:ident, $depth:literal) => {
        #[inline(always)]
        fn $name(columns: *const i16, weights: *const u8) -> [i32; 4] {
            let (mut a00, mut a01, mut a10, mut a11) = (0i32, 0i32, 0i32, 0i32);
            // SAFETY: the caller (`dot_2x2_rows`, `pairs_of_columns`) has checked that `columns`
            // holds `2 · $depth` halves (8-aligned, as `Columns` is) and that
            // `weights` points to a 4-aligned slice of `4 · $depth` bytes:
            // channel 0's `2 · $depth`, then channel 1's. Group g reads the words at
            // `columns + 16g + {0, 4, 8, 12}` bytes and at `weights + 8g + {0,
            // 4}` and `+ 2 · $depth + 8g + {0, 4}`: inside both. It writes
            // only the registers it names; no stack; the flags untouched.
            unsafe {
                core::arch::asm!(
                    ".rept {groups}",
                    "ldrd {x0}, {x1}, [{c}], #16",
                    "ldrd {y0}, {y1}, [{c}, #-8]",
                    both_channels!(),
                    ".endr",
                    groups = const $depth / 4,
                    second = const 2 * $depth - 8,
                    c = inout(reg) columns => _,
                    w = inout(reg) weights => _,
                    a00 = inout(reg) a00,
                    a01 = inout(reg) a01,
                    a10 = inout(reg) a10,
                    a11 = inout(reg) a11,
                    t0 = out(reg) _,
                    t1 = out(reg) _,
                    x0 = out(reg) _,
                    x1 = out(reg) _,
                    y0 = out(reg) _,
                    y1 = out(reg) _,
                    options(nostack, readonly, preserves_flags),
                );
            }
            [a00, a01, a10, a11]
        }
    };
}

unrolled!(tile_72, 72);
unrolled!(tile_144, 144);
unrolled!(tile_216, 216);
unrolled!(tile_288, 288);
unrolled!(tile_432, 432);

/// The tile of [`dot_2x2_window`] unrolled for one input shape, `$c`
/// channels of side `$n`: per kernel row, `3 · $c / 4` groups read both
/// pixels' words straight from the input (pixel 1 `$c` values on), then a
/// jump to the next input row; 12 instructions a group as in [`unrolled`],
/// and no gather.
macro_rules! window {
    ($name:ident, $c:literal, $n:literal) => {
        #[inline(always)]
        fn $name(src: *const i16, weights: *const u8) -> [i32; 4] {
            let (mut a00, mut a01, mut a10, mut a11) = (0i32, 0i32, 0i32, 0i32);
            // SAFETY: the caller (`dot_2x2_window`, `pairs_of_window`) has checked that `src`
            // points to a 4-aligned slice of at least `(2 · $n + 4) · $c`
            // values and `weights` to a 4-aligned slice of `36 · $c` bytes
            // (both channels' `9 · $c` weights). Kernel row `ky`, group `g`
            // reads the words at `src + 2 · (ky · $n · $c + 4g) + {0, 4}` bytes
            // and `2 · $c` bytes further on: the last, `ky = 2` and
            // `4g = 3 · $c - 4`, ends at value `2 · $n · $c + 4 · $c`, inside
            // `src`; and the weights at `8j + {0, 4}` and `18 · $c + 8j +
            // {0, 4}` for `j < 9 · $c / 4`: inside `weights`. It writes only
            // the registers it names; no stack; the flags untouched.
            unsafe {
                core::arch::asm!(
                    ".rept 3",
                    ".rept {groups}",
                    "ldrd {y0}, {y1}, [{p}, #{pixel1}]",
                    "ldrd {x0}, {x1}, [{p}], #8",
                    both_channels!(),
                    ".endr",
                    "addw {p}, {p}, #{jump}",
                    ".endr",
                    groups = const 3 * $c / 4,
                    pixel1 = const 2 * $c,
                    second = const 18 * $c - 8,
                    jump = const 2 * ($n - 3) * $c,
                    p = inout(reg) src => _,
                    w = inout(reg) weights => _,
                    a00 = inout(reg) a00,
                    a01 = inout(reg) a01,
                    a10 = inout(reg) a10,
                    a11 = inout(reg) a11,
                    t0 = out(reg) _,
                    t1 = out(reg) _,
                    x0 = out(reg) _,
                    x1 = out(reg) _,
                    y0 = out(reg) _,
                    y1 = out(reg) _,
                    options(nostack, readonly, preserves_flags),
                );
            }
            [a00, a01, a10, a11]
        }
    };
}

window!(window_8x64, 8, 64);
window!(window_8x32, 8, 32);
window!(window_16x32, 16, 32);
window!(window_16x16, 16, 16);
window!(window_32x16, 32, 16);

/// Whether [`dot_2x2_window`] has an unrolled tile for this input shape:
/// the single-input 3x3 convolutions of the spec.
#[inline(always)]
pub fn reads_windows(c: usize, n: usize) -> bool {
    matches!((c, n), (8, 64) | (8, 32) | (16, 32) | (16, 16) | (32, 16))
}

/// [`super::dot_2x2_window`] with `SMLAD`: the shape's [`window`] tile
/// where the slices are long enough and 4-aligned, else the portable sum.
/// Out of line: the loops of [`pairs_of_window`] inline their own copies
/// of the tiles, and this one serves every other caller (pairs not within
/// half range, and the start-up checks), 8.7 KiB of flash once instead of
/// at each call site.
#[inline(never)]
pub fn dot_2x2_window(src: &[i16], c: usize, n: usize, rows: &[u8]) -> [i32; 4] {
    let fits = (2 * n + 4) * c <= src.len() && 36 * c <= rows.len();
    let aligned = (src.as_ptr() as usize | rows.as_ptr() as usize).is_multiple_of(4);
    if !fits || !aligned {
        return super::dot_2x2_window_portable(src, c, n, rows);
    }
    let (s, w) = (src.as_ptr(), rows.as_ptr());
    match (c, n) {
        (8, 64) => window_8x64(s, w),
        (8, 32) => window_8x32(s, w),
        (16, 32) => window_16x32(s, w),
        (16, 16) => window_16x16(s, w),
        (32, 16) => window_32x16(s, w),
        _ => super::dot_2x2_window_portable(src, c, n, rows),
    }
}

/// [`super::pairs_of_window`] with `SMLAD`: for the shapes of
/// [`reads_windows`], [`window_pairs`] compiled for the shape.
#[inline(always)]
pub fn pairs_of_window(
    src: &[i16],
    c: usize,
    n: usize,
    weights: &[u8],
    pairs: &[Pair],
    px0: &mut [i16],
    px1: &mut [i16],
) -> bool {
    match (c, n) {
        (8, 64) => window_pairs::<8, 64>(src, weights, pairs, px0, px1),
        (8, 32) => window_pairs::<8, 32>(src, weights, pairs, px0, px1),
        (16, 32) => window_pairs::<16, 32>(src, weights, pairs, px0, px1),
        (16, 16) => window_pairs::<16, 16>(src, weights, pairs, px0, px1),
        (32, 16) => window_pairs::<32, 16>(src, weights, pairs, px0, px1),
        _ => false,
    }
}

/// [`pairs_of_window`] for `C` channels of side `N`: the shape's [`window`]
/// tile, then [`requantize_pair_half_range`], for each pair in one loop,
/// the checks [`dot_2x2_window`] makes per tile made once. Measured, the
/// per-tile dispatch, checks and the sums' join through the stack came to
/// about 60 instructions a tile on the 8-channel layers. Out of line: one
/// copy a shape, which the convolution and the start-up check share (the
/// call costs a few instructions a pixel pair, not a tile).
#[inline(never)]
fn window_pairs<const C: usize, const N: usize>(
    src: &[i16],
    weights: &[u8],
    pairs: &[Pair],
    px0: &mut [i16],
    px1: &mut [i16],
) -> bool {
    let fits = (2 * N + 4) * C <= src.len();
    let aligned = (src.as_ptr() as usize | weights.as_ptr() as usize).is_multiple_of(4);
    if !fits || !aligned {
        return false;
    }
    let s = src.as_ptr();
    // `C` and `N` are constants: each copy keeps one arm.
    match (C, N) {
        (8, 64) => each_pair(36 * C, weights, pairs, px0, px1, |w| window_8x64(s, w)),
        (8, 32) => each_pair(36 * C, weights, pairs, px0, px1, |w| window_8x32(s, w)),
        (16, 32) => each_pair(36 * C, weights, pairs, px0, px1, |w| window_16x32(s, w)),
        (16, 16) => each_pair(36 * C, weights, pairs, px0, px1, |w| window_16x16(s, w)),
        (32, 16) => each_pair(36 * C, weights, pairs, px0, px1, |w| window_32x16(s, w)),
        _ => false,
    }
}

/// [`super::pairs_of_columns`] with `SMLAD`: at the spec's depths,
/// [`columns_pairs`] compiled for the depth.
#[inline(always)]
pub fn pairs_of_columns(
    columns: &Columns,
    depth: usize,
    weights: &[u8],
    pairs: &[Pair],
    px0: &mut [i16],
    px1: &mut [i16],
) -> bool {
    match depth {
        72 => columns_pairs::<72>(columns, weights, pairs, px0, px1),
        144 => columns_pairs::<144>(columns, weights, pairs, px0, px1),
        216 => columns_pairs::<216>(columns, weights, pairs, px0, px1),
        288 => columns_pairs::<288>(columns, weights, pairs, px0, px1),
        432 => columns_pairs::<432>(columns, weights, pairs, px0, px1),
        _ => false,
    }
}

/// [`pairs_of_columns`] at depth `D`: the depth's [`unrolled`] tile, then
/// [`requantize_pair_half_range`], for each pair in one loop; out of line
/// as [`window_pairs`].
#[inline(never)]
fn columns_pairs<const D: usize>(
    columns: &Columns,
    weights: &[u8],
    pairs: &[Pair],
    px0: &mut [i16],
    px1: &mut [i16],
) -> bool {
    let fits = 2 * D <= columns.halves.len();
    if !fits || !(weights.as_ptr() as usize).is_multiple_of(4) {
        return false;
    }
    let c = columns.halves.as_ptr();
    // `D` is a constant: each copy keeps one arm.
    match D {
        72 => each_pair(4 * D, weights, pairs, px0, px1, |w| tile_72(c, w)),
        144 => each_pair(4 * D, weights, pairs, px0, px1, |w| tile_144(c, w)),
        216 => each_pair(4 * D, weights, pairs, px0, px1, |w| tile_216(c, w)),
        288 => each_pair(4 * D, weights, pairs, px0, px1, |w| tile_288(c, w)),
        432 => each_pair(4 * D, weights, pairs, px0, px1, |w| tile_432(c, w)),
        _ => false,
    }
}

/// The loop of [`pairs_of_window`] and [`pairs_of_columns`]: for each pair
/// (`pairs` [within half range](Pair::within_half_range)), `tile` on its
/// `rows_bytes` weight bytes (4-aligned where `weights` is: `rows_bytes`
/// is a multiple of 4), the sums requantized and stored. False, nothing
/// written, unless `weights` holds every pair's rows and both pixels'
/// outputs have room for every pair's two channels.
#[inline(always)]
fn each_pair(
    rows_bytes: usize,
    weights: &[u8],
    pairs: &[Pair],
    px0: &mut [i16],
    px1: &mut [i16],
    tile: impl Fn(*const u8) -> [i32; 4],
) -> bool {
    let count = pairs.len();
    let room = 2 * count <= px0.len().min(px1.len());
    if count.saturating_mul(rows_bytes) > weights.len() || !room {
        return false;
    }
    let outputs = px0.chunks_exact_mut(2).zip(px1.chunks_exact_mut(2));
    for ((rows, pair), (o0, o1)) in weights.chunks_exact(rows_bytes).zip(pairs).zip(outputs) {
        // Each chunk is the `rows_bytes` the tile reads, 4-aligned.
        let [r0, r1] = requantize_pair_half_range(pair, tile(rows.as_ptr()));
        o0.copy_from_slice(&r0);
        o1.copy_from_slice(&r1);
    }
    true
}

/// [`super::dot_2x2_rows`] with `SMLAD`: at the spec's depths, with
/// 4-aligned weights, one [`unrolled`] tile; else [`dot_2x2`] of the two
/// rows. Out of line, as [`dot_2x2_window`] (14 KiB of flash once).
#[inline(never)]
pub fn dot_2x2_rows(columns: &Columns, depth: usize, rows: &[u8]) -> [i32; 4] {
    let fits = 4 * depth <= rows.len() && 2 * depth <= columns.halves.len();
    if fits && (rows.as_ptr() as usize).is_multiple_of(4) {
        // `rows` holds both channels' `2 · depth` bytes and `columns`
        // both pixels' `depth` values (checked just above).
        let (c, w) = (columns.halves.as_ptr(), rows.as_ptr());
        match depth {
            72 => return tile_72(c, w),
            144 => return tile_144(c, w),
            216 => return tile_216(c, w),
            288 => return tile_288(c, w),
            432 => return tile_432(c, w),
            _ => {}
        }
    }
    let (w0, w1) = rows.split_at(rows.len().min(2 * depth));
    dot_2x2(columns, depth, w0, w1)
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
        let (u, v) = (super::portable::weight(w0, k), super::portable::weight(w1, k));
        acc[0] = acc[0].wrapping_add(u * a);
        acc[1] = acc[1].wrapping_add(u * b);
        acc[2] = acc[2].wrapping_add(v * a);
        acc[3] = acc[3].wrapping_add(v * b);
    }
    acc
}

/// [`super::sum_halves`] with `SMLAD`: each word times `0x0001_0001` adds
/// both its halves (modulo 2^32, as the wrapping sum), four instructions a
/// word; an odd last half-word in Rust.
#[inline(always)]
pub fn sum_halves(bytes: &[u8]) -> i32 {
    let words = bytes.len() / 4;
    let mut sum = 0i32;
    if words > 0 {
        // SAFETY: reads the `words` words at `bytes` (inside it: `4 · words
        // <= len`) with LDR, which the Cortex-M4/M7 allow unaligned; writes
        // only the registers it names; no stack; the flags are clobbered.
        unsafe {
            core::arch::asm!(
                "2:",
                "ldr {t}, [{p}], #4",
                "smlad {sum}, {t}, {ones}, {sum}",
                "subs {n}, {n}, #1",
                "bne 2b",
                p = inout(reg) bytes.as_ptr() => _,
                n = inout(reg) words => _,
                sum = inout(reg) sum,
                ones = in(reg) 0x0001_0001u32,
                t = out(reg) _,
                options(nostack, readonly),
            );
        }
    }
    let tail = bytes.get(4 * words..).unwrap_or(&[]);
    sum.wrapping_add(super::sum_halves_portable(tail))
}

/// [`Pair::requantize`] in assembly for a pair [within half
/// range](Pair::within_half_range): 9.5 instructions an output, against
/// [`requantize_pair`]'s 19. With `x = bias + sum` in `[-2^30, 2^30)`:
/// - `2x` fits, and `SMMULR(2x, m) = (2x · m + 2^31) >> 32` is the high
///   multiply `(x · m + 2^30) >> 31` itself; the doubling joins the bias add
///   (`2 · bias + (sum << 1)`, wrapping as the scalar add does, so exact
///   once the true `2x` fits);
/// - the high part `h` is within `2^30`, so the rounding right shift by
///   `r >= 1`, ties away from zero, is `(h + 2^(r−1) − (h < 0)) >> r` with
///   no overflow (`h >> 31` is the `−1`);
/// - the zero point is added with saturation (`QADD`) and the result
///   saturated to `i16` (`SSAT`), which leaves the clamp to `[min, max]`
///   (inside `i16`) the same; the two channels of a pixel are then packed
///   in one word and clamped as halves (`SSUB16` sets the lanes' flags,
///   `SEL` picks).
///
/// [`super::check_requantize`] holds it to the scalar path on the device.
#[inline(always)]
pub fn requantize_pair_half_range(pair: &Pair, [s00, s01, s10, s11]: [i32; 4]) -> [[i16; 2]; 2] {
    let (doubled_bias, halves, [min, max]) = pair.half_range_constants();
    let channel = |c: usize, sums: [i32; 2]| -> [i32; 2] {
        let (Some(requantizer), Some(&b2), Some(&half)) =
            (pair.requantizers.get(c), doubled_bias.get(c), halves.get(c))
        else {
            return [0; 2];
        };
        let (multiplier, _, right, _) = requantizer.parts();
        let [mut x0, mut x1] = sums;
        // SAFETY: register arithmetic only: no memory, no stack; the flags
        // are clobbered (`QADD` may set the sticky Q flag, read by nothing).
        unsafe {
            core::arch::asm!(
                "add {x0}, {b2}, {x0}, lsl #1",
                "add {x1}, {b2}, {x1}, lsl #1",
                "smmulr {x0}, {x0}, {m}",
                "smmulr {x1}, {x1}, {m}",
                "add {t}, {half}, {x0}, asr #31",
                "add {x0}, {x0}, {t}",
                "asr {x0}, {x0}, {r}",
                "add {t}, {half}, {x1}, asr #31",
                "add {x1}, {x1}, {t}",
                "asr {x1}, {x1}, {r}",
                "qadd {x0}, {x0}, {zp}",
                "qadd {x1}, {x1}, {zp}",
                "ssat {x0}, #16, {x0}",
                "ssat {x1}, #16, {x1}",
                x0 = inout(reg) x0,
                x1 = inout(reg) x1,
                b2 = in(reg) b2,
                m = in(reg) multiplier,
                half = in(reg) half,
                r = in(reg) right,
                zp = in(reg) pair.zero_point,
                t = out(reg) _,
                options(pure, nomem, nostack),
            );
        }
        [x0, x1]
    };
    let [c0p0, c0p1] = channel(0, [s00, s01]);
    let [c1p0, c1p1] = channel(1, [s10, s11]);
    let (mut p0, mut p1) = (c0p0, c0p1);
    // SAFETY: register arithmetic only, as above; `SEL` reads the lanes'
    // flags the `SSUB16` just before it set.
    unsafe {
        core::arch::asm!(
            "pkhbt {p0}, {p0}, {c1p0}, lsl #16",
            "pkhbt {p1}, {p1}, {c1p1}, lsl #16",
            "ssub16 {t}, {p0}, {min}",
            "sel {p0}, {p0}, {min}",
            "ssub16 {t}, {p1}, {min}",
            "sel {p1}, {p1}, {min}",
            "ssub16 {t}, {p0}, {max}",
            "sel {p0}, {max}, {p0}",
            "ssub16 {t}, {p1}, {max}",
            "sel {p1}, {max}, {p1}",
            p0 = inout(reg) p0,
            p1 = inout(reg) p1,
            c1p0 = in(reg) c1p0,
            c1p1 = in(reg) c1p1,
            min = in(reg) min,
            max = in(reg) max,
            t = out(reg) _,
            options(pure, nomem, nostack),
        );
    }
    let unpack = |w: i32| [w as i16, (w >> 16) as i16];
    [unpack(p0), unpack(p1)]
}

/// [`Pair::requantize`] in assembly, for a pair whose requantizers shift
/// right only and whose multipliers are not `i32::MIN`
/// ([`Pair::shifts_right_only`]): per channel, both pixels' outputs in one
/// block, 19 instructions each. Step by step what
/// [`crate::quant::Requantizer::to_activation`] computes:
/// `x = sum + bias` (wrapping); the high multiply `(x · m + 2^30) >> 31`
/// (`SMULL`, a 64-bit add, the two halves joined; it cannot saturate with
/// `m != i32::MIN`); the rounding right shift by `r`, ties away from zero
/// (`(h >> r) + ((h & mask) > (mask >> 1) + (h < 0))`); the zero point
/// added with saturation (`QADD`); the clamp to `[min, max]`, the lower
/// bound first. [`super::check_requantize`] holds it to the scalar path
/// on the device.
#[inline(always)]
pub fn requantize_pair(pair: &Pair, [s00, s01, s10, s11]: [i32; 4]) -> [[i16; 2]; 2] {
    let channel = |c: usize, sums: [i32; 2]| -> [i16; 2] {
        let (Some(requantizer), Some(&bias)) = (pair.requantizers.get(c), pair.bias.get(c)) else {
            return [0; 2];
        };
        let (multiplier, _, right, mask) = requantizer.parts();
        let [mut x0, mut x1] = sums;
        // SAFETY: register arithmetic only: no memory, no stack; the flags
        // are clobbered (and the `IT` blocks read only what the `CMP` just
        // before each set).
        unsafe {
            core::arch::asm!(
                "add {x0}, {x0}, {bias}",
                "add {x1}, {x1}, {bias}",
                "smull {lo}, {x0}, {x0}, {m}",
                "adds {lo}, {lo}, #0x40000000",
                "adc {x0}, {x0}, #0",
                "lsls {x0}, {x0}, #1",
                "orr {x0}, {x0}, {lo}, lsr #31",
                "and {lo}, {x0}, {mask}",
                "asr {t}, {mask}, #1",
                "add {t}, {t}, {x0}, lsr #31",
                "asr {x0}, {x0}, {r}",
                "cmp {lo}, {t}",
                "it gt",
                "addgt {x0}, {x0}, #1",
                "qadd {x0}, {x0}, {zp}",
                "cmp {x0}, {min}",
                "it lt",
                "movlt {x0}, {min}",
                "cmp {x0}, {max}",
                "it gt",
                "movgt {x0}, {max}",
                "smull {lo}, {x1}, {x1}, {m}",
                "adds {lo}, {lo}, #0x40000000",
                "adc {x1}, {x1}, #0",
                "lsls {x1}, {x1}, #1",
                "orr {x1}, {x1}, {lo}, lsr #31",
                "and {lo}, {x1}, {mask}",
                "asr {t}, {mask}, #1",
                "add {t}, {t}, {x1}, lsr #31",
                "asr {x1}, {x1}, {r}",
                "cmp {lo}, {t}",
                "it gt",
                "addgt {x1}, {x1}, #1",
                "qadd {x1}, {x1}, {zp}",
                "cmp {x1}, {min}",
                "it lt",
                "movlt {x1}, {min}",
                "cmp {x1}, {max}",
                "it gt",
                "movgt {x1}, {max}",
                x0 = inout(reg) x0,
                x1 = inout(reg) x1,
                bias = in(reg) bias,
                m = in(reg) multiplier,
                mask = in(reg) mask,
                r = in(reg) right,
                zp = in(reg) pair.zero_point,
                min = in(reg) pair.min,
                max = in(reg) pair.max,
                lo = out(reg) _,
                t = out(reg) _,
                options(pure, nomem, nostack),
            );
        }
        [x0 as i16, x1 as i16]
    };
    let [c0p0, c0p1] = channel(0, [s00, s01]);
    let [c1p0, c1p1] = channel(1, [s10, s11]);
    [[c0p0, c1p0], [c0p1, c1p1]]
}
