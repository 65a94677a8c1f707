//! 2x2 max-pool, stride 2, channels-last. The output keeps the input's scale
//! and zero point, so the maximum of the quantized values is the quantized maximum.

use crate::error::Error;

fn check(channels: usize, size: usize, input: &[i16], out: &[i16]) -> Result<(), Error> {
    let ok =
        channels > 0 && size.is_multiple_of(2) && input.len() == channels * size * size && out.len() * 4 == input.len();
    if ok {
        Ok(())
    } else {
        Err(Error::Shape)
    }
}

/// Fast path: two input rows at a time; each output pixel is the lane-wise
/// maximum of four contiguous pixels' channels. `size` is the input side.
pub fn max_pool_2x2(channels: usize, size: usize, input: &[i16], out: &mut [i16]) -> Result<(), Error> {
    check(channels, size, input, out)?;
    // `.max(1)` and `split_at_checked` only let the compiler see there is no panic: `check` holds.
    let (c, row) = (channels.max(1), (size * channels).max(1));
    for (rows, out_row) in input
        .chunks_exact((2 * row).max(1))
        .zip(out.chunks_exact_mut((row / 2).max(1)))
    {
        let Some((top, bottom)) = rows.split_at_checked(row) else {
            continue;
        };
        let pairs = top
            .chunks_exact((2 * c).max(1))
            .zip(bottom.chunks_exact((2 * c).max(1)));
        for (o, (t, b)) in out_row.chunks_exact_mut(c).zip(pairs) {
            let (Some((t0, t1)), Some((b0, b1))) = (t.split_at_checked(c), b.split_at_checked(c)) else {
                continue;
            };
            for ((((o, &p), &q), &r), &s) in o.iter_mut().zip(t0).zip(t1).zip(b0).zip(b1) {
                *o = p.max(q).max(r.max(s));
            }
        }
    }
    Ok(())
}

/// Reference: each output is the maximum over its four inputs, by index.
pub fn max_pool_2x2_reference(channels: usize, size: usize, input: &[i16], out: &mut [i16]) -> Result<(), Error> {
    check(channels, size, input, out)?;
    let half = size / 2;
    for y in 0..half {
        for x in 0..half {
            for c in 0..channels {
                let at = |dy: usize, dx: usize| input[((2 * y + dy) * size + 2 * x + dx) * channels + c];
                out[(y * half + x) * channels + c] = [at(0, 0), at(0, 1), at(1, 0), at(1, 1)]
                    .into_iter()
                    .max()
                    .unwrap_or(i16::MIN);
            }
        }
    }
    Ok(())
}
