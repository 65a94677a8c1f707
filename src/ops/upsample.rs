//! Nearest-neighbour upsampling x2: every input cell becomes a 2x2 block.
//! Scale and zero point are unchanged.

use crate::Error;

fn check(channels: usize, size: usize, input: &[i8], out: &[i8]) -> Result<(), Error> {
    if input.len() == channels * size * size && out.len() == 4 * input.len() {
        Ok(())
    } else {
        Err(Error::Shape)
    }
}

/// Fast path: each input row is widened once and written to two output rows.
/// `size` is the input side.
pub fn upsample_2x(channels: usize, size: usize, input: &[i8], out: &mut [i8]) -> Result<(), Error> {
    check(channels, size, input, out)?;
    // `.max(1)` and `split_at_mut_checked` only let the compiler see there is no panic: `check` holds.
    let wide = 2 * size;
    for (in_row, out_rows) in input
        .chunks_exact(size.max(1))
        .zip(out.chunks_exact_mut((2 * wide).max(1)))
    {
        let Some((first, second)) = out_rows.split_at_mut_checked(wide) else {
            continue;
        };
        for (pair, &v) in first.chunks_exact_mut(2).zip(in_row) {
            pair.fill(v);
        }
        for (s, &f) in second.iter_mut().zip(first.iter()) {
            *s = f;
        }
    }
    Ok(())
}

/// Reference: output `(y, x)` is input `(y / 2, x / 2)`.
pub fn upsample_2x_reference(channels: usize, size: usize, input: &[i8], out: &mut [i8]) -> Result<(), Error> {
    check(channels, size, input, out)?;
    let wide = 2 * size;
    for c in 0..channels {
        for y in 0..wide {
            for x in 0..wide {
                out[(c * wide + y) * wide + x] = input[(c * size + y / 2) * size + x / 2];
            }
        }
    }
    Ok(())
}
