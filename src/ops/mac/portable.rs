//! The safe back end, compiled everywhere: one reduction index at a time
//! ([`dot_2x2_portable`], what every other path is held to), and the same
//! shaped for the autovectorizer.

#[cfg(not(eomap_dsp))]
use super::HALVES;
use super::{Columns, GROUP};

/// Weight `k` of a row of little-endian `i16` weights (0 past the end).
#[inline(always)]
pub(super) fn weight(row: &[u8], k: usize) -> i32 {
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
pub(super) fn accumulate_2x2(acc: &mut [i32; 4], columns: &Columns, w0: &[u8], w1: &[u8], ks: core::ops::Range<usize>) {
    for k in ks {
        let (a, b) = (columns.get(0, k), columns.get(1, k));
        let (u, v) = (weight(w0, k), weight(w1, k));
        acc[0] = acc[0].wrapping_add(u * a);
        acc[1] = acc[1].wrapping_add(u * b);
        acc[2] = acc[2].wrapping_add(v * a);
        acc[3] = acc[3].wrapping_add(v * b);
    }
}

/// The safe [`super::dot_2x2_window`]: the 2x2 tile of output pixels
/// `(y, x)`, `(y, x + 1)` of a 3x3, dilation-1 convolution over one
/// channels-last input of `c` channels and side `n`, read straight from the
/// input (`src` starting at the window's top-left pixel, `(y - 1, x - 1)`)
/// instead of from gathered columns: reduction index `(ky · 3 + kx) · c + ci`
/// is `src[ky · n · c + kx · c + ci]` for pixel 0, `c` values on for pixel
/// 1. `rows`: both channels' weight rows, adjacent. Missing values count as 0.
pub fn dot_2x2_window_portable(src: &[i16], c: usize, n: usize, rows: &[u8]) -> [i32; 4] {
    let depth = 9 * c;
    let (w0, w1) = rows.split_at(rows.len().min(2 * depth));
    let mut acc = [0i32; 4];
    for ky in 0..3 {
        for j in 0..3 * c {
            let (k, at) = (ky * 3 * c + j, ky * n * c + j);
            let a = src.get(at).map_or(0, |&v| v as i32);
            let b = src.get(at + c).map_or(0, |&v| v as i32);
            let (u, v) = (weight(w0, k), weight(w1, k));
            acc[0] = acc[0].wrapping_add(u * a);
            acc[1] = acc[1].wrapping_add(u * b);
            acc[2] = acc[2].wrapping_add(v * a);
            acc[3] = acc[3].wrapping_add(v * b);
        }
    }
    acc
}

/// The safe path shaped for the autovectorizer (columns in reduction order):
/// one plain `i16 × i16 → i32` sum per output, the pattern LLVM turns into
/// widening multiply-adds (`pmaddwd`).
#[cfg(not(eomap_dsp))]
#[inline(always)]
pub(super) fn dot_2x2_vectorizable(columns: &Columns, depth: usize, w0: &[u8], w1: &[u8]) -> [i32; 4] {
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

/// The safe [`copy_run`].
#[cfg_attr(eomap_dsp, allow(dead_code))]
pub(super) fn copy_run_portable(dst: &mut [i16], src: &[i16]) {
    for (group, four) in dst.chunks_mut(2 * GROUP).zip(src.chunks_exact(GROUP)) {
        for (h, &v) in group.iter_mut().zip(four) {
            *h = v;
        }
    }
}
