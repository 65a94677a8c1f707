//! 2x2 max-pool, stride 2. The output keeps the input's scale and zero
//! point, so the maximum of int8 values is the int8 of the maximum.

use crate::Error;

fn check(channels: usize, size: usize, input: &[i8], out: &[i8]) -> Result<(), Error> {
    let ok = size % 2 == 0 && input.len() == channels * size * size && out.len() * 4 == input.len();
    if ok {
        Ok(())
    } else {
        Err(Error::Shape)
    }
}

/// Fast path: two input rows at a time, pairs of columns by `chunks_exact`.
/// `size` is the input side.
pub fn max_pool_2x2(channels: usize, size: usize, input: &[i8], out: &mut [i8]) -> Result<(), Error> {
    check(channels, size, input, out)?;
    // `.max(1)` and `split_at_checked` only let the compiler see there is no panic: `check` holds.
    let half = (size / 2).max(1);
    for (rows, out_row) in input.chunks_exact((2 * size).max(1)).zip(out.chunks_exact_mut(half)) {
        let Some((top, bottom)) = rows.split_at_checked(size) else {
            continue;
        };
        for ((o, t), b) in out_row.iter_mut().zip(top.chunks_exact(2)).zip(bottom.chunks_exact(2)) {
            *o = t[0].max(t[1]).max(b[0]).max(b[1]);
        }
    }
    Ok(())
}

/// Reference: each output is the maximum over its four inputs, by index.
pub fn max_pool_2x2_reference(channels: usize, size: usize, input: &[i8], out: &mut [i8]) -> Result<(), Error> {
    check(channels, size, input, out)?;
    let half = size / 2;
    for c in 0..channels {
        for y in 0..half {
            for x in 0..half {
                let at = |dy: usize, dx: usize| input[(c * size + 2 * y + dy) * size + 2 * x + dx];
                out[(c * half + y) * half + x] = [at(0, 0), at(0, 1), at(1, 0), at(1, 1)]
                    .into_iter()
                    .max()
                    .unwrap_or(i8::MIN);
            }
        }
    }
    Ok(())
}
