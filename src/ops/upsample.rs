//! Nearest-neighbour upsampling x2, channels-last: every input pixel becomes
//! a 2x2 block. Scale and zero point are unchanged.

use crate::error::Error;

fn check(channels: usize, size: usize, input: &[i16], out: &[i16]) -> Result<(), Error> {
    if channels > 0 && input.len() == channels * size * size && out.len() == 4 * input.len() {
        Ok(())
    } else {
        Err(Error::Shape)
    }
}

/// Fast path: each input row is widened once (every pixel's channels copied
/// twice) and the widened row written again below. `size` is the input side.
pub fn upsample_2x(channels: usize, size: usize, input: &[i16], out: &mut [i16]) -> Result<(), Error> {
    check(channels, size, input, out)?;
    // `.max(1)` and `split_at_mut_checked` only let the compiler see there is no panic: `check` holds.
    let (c, row) = (channels.max(1), (size * channels).max(1));
    for (in_row, out_rows) in input.chunks_exact(row).zip(out.chunks_exact_mut((4 * row).max(1))) {
        let Some((first, second)) = out_rows.split_at_mut_checked(2 * row) else {
            continue;
        };
        double_row(c, in_row, first);
        if second.len() == first.len() {
            second.copy_from_slice(first);
        }
    }
    Ok(())
}

/// One row upsampled horizontally: every `c`-channel pixel of `in_row`
/// written twice into `out` (twice its length). The convolution reading an
/// upsampled input keeps its kernel rows this way ([`super::conv::Conv::upsampled`]).
#[inline]
pub(crate) fn double_row(c: usize, in_row: &[i16], out: &mut [i16]) {
    let c = c.max(1);
    if c.is_multiple_of(2) {
        // Word by word (two activations): a short `copy_from_slice` is a
        // `memcpy` call on the Cortex-M7, which for 16-byte pixels cost 2.5x
        // these loads and stores.
        for (pair, pixel) in out.chunks_exact_mut((2 * c).max(1)).zip(in_row.chunks_exact(c)) {
            let (left, right) = pair.split_at_mut(c.min(pair.len()));
            for ((l, r), word) in left
                .chunks_exact_mut(2)
                .zip(right.chunks_exact_mut(2))
                .zip(pixel.chunks_exact(2))
            {
                l.copy_from_slice(word);
                r.copy_from_slice(word);
            }
        }
        return;
    }
    for (pair, pixel) in out.chunks_exact_mut((2 * c).max(1)).zip(in_row.chunks_exact(c)) {
        let Some((left, right)) = pair.split_at_mut_checked(c) else {
            continue;
        };
        // Equal lengths by construction; the tests only let the compiler see it.
        if left.len() == pixel.len() && right.len() == pixel.len() {
            left.copy_from_slice(pixel);
            right.copy_from_slice(pixel);
        }
    }
}

/// Reference: output `(y, x, c)` is input `(y / 2, x / 2, c)`.
pub fn upsample_2x_reference(channels: usize, size: usize, input: &[i16], out: &mut [i16]) -> Result<(), Error> {
    check(channels, size, input, out)?;
    let wide = 2 * size;
    for y in 0..wide {
        for x in 0..wide {
            for c in 0..channels {
                out[(y * wide + x) * channels + c] = input[((y / 2) * size + x / 2) * channels + c];
            }
        }
    }
    Ok(())
}
