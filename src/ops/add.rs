//! Element-wise addition of two int8 tensors of different scales, as
//! TFLite's int8 ADD: both inputs are shifted left by 20 bits for headroom,
//! rescaled to a common scale (twice the larger input scale), summed, and the
//! sum requantized to the output scale.

use super::mac::{self, Mac, Tabulated};
use crate::quant::{reference as exact, Requantizer};
use crate::Error;

/// Headroom bits of the int8 ADD (TFLite's `left_shift`).
pub const LEFT_SHIFT: u32 = 20;

/// Zero points and the three requantizations of an addition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Add {
    /// Zero point of the first input.
    pub a_zero_point: i32,
    /// Zero point of the second input.
    pub b_zero_point: i32,
    /// Zero point of the output.
    pub out_zero_point: i32,
    /// `a_scale / (2 · max scale)` as `(multiplier, shift)`.
    pub a_requant: (i32, i32),
    /// `b_scale / (2 · max scale)` as `(multiplier, shift)`.
    pub b_requant: (i32, i32),
    /// `2 · max scale / (2^20 · out_scale)` as `(multiplier, shift)`.
    pub out_requant: (i32, i32),
}

fn check(a: &[i8], b: &[i8], out: &[i8]) -> Result<(), Error> {
    if a.len() == b.len() && a.len() == out.len() {
        Ok(())
    } else {
        Err(Error::Shape)
    }
}

/// Largest `|M · ((x − z) · 2^20)|` over int8 inputs `x`: one input's
/// rescaled term. The requantization is monotone in `x`, so the extremes
/// `x = -128` and `x = 127` bound it.
pub fn rescaled_bound(zero_point: i32, (multiplier, shift): (i32, i32)) -> u32 {
    let r = Requantizer::new(multiplier, shift);
    let at =
        |x: i32| r.apply(((x as i64 - zero_point as i64) << LEFT_SHIFT).clamp(i32::MIN as i64, i32::MAX as i64) as i32);
    at(-128).unsigned_abs().max(at(127).unsigned_abs())
}

impl Add {
    /// Whether the sum of the two rescaled inputs fits an `i32` for every
    /// pair of int8 inputs (TFLite keeps the input multipliers below 1/2 so
    /// that it does; a parsed blob always does, `Weights::parse` checks it).
    pub fn fits(&self) -> bool {
        let worst = rescaled_bound(self.a_zero_point, self.a_requant) as u64
            + rescaled_bound(self.b_zero_point, self.b_requant) as u64;
        worst <= i32::MAX as u64 && self.a_zero_point.unsigned_abs() <= 128 && self.b_zero_point.unsigned_abs() <= 128
    }
}

/// Fast path: an int8 input has only 256 values, so each input's rescaling
/// is tabulated once (256 `i32`s per input, on the stack), leaving one table
/// look-up per input and one requantization per element (eight at a time
/// with AVX2 on the host, [`mac::with_vector_extensions`]).
pub fn add(p: &Add, a: &[i8], b: &[i8], out: &mut [i8]) -> Result<(), Error> {
    check(a, b, out)?;
    if !p.fits() {
        return Err(Error::Overflow);
    }
    let table = |zero_point: i32, (multiplier, shift): (i32, i32)| -> [i32; 256] {
        let r = Requantizer::new(multiplier, shift);
        core::array::from_fn(|i| r.apply(((i as i32 - 128) - zero_point) << LEFT_SHIFT))
    };
    let tabulated = Tabulated::new(
        table(p.a_zero_point, p.a_requant),
        table(p.b_zero_point, p.b_requant),
        Requantizer::new(p.out_requant.0, p.out_requant.1),
        p.out_zero_point,
    );
    mac::with_vector_extensions(Fast {
        t: &tabulated,
        a,
        b,
        out,
    });
    Ok(())
}

/// [`Mac::add_tabulated`] as a [`mac::Kernel`].
struct Fast<'t, 'a, 'o> {
    t: &'t Tabulated,
    a: &'a [i8],
    b: &'a [i8],
    out: &'o mut [i8],
}

impl mac::Kernel for Fast<'_, '_, '_> {
    type Output = ();
    #[inline(always)]
    fn run<M: Mac>(self) {
        M::add_tabulated(self.t, self.a, self.b, self.out)
    }
}

/// Reference: the same steps from the exact requantization, in `i64`.
pub fn add_reference(p: &Add, a: &[i8], b: &[i8], out: &mut [i8]) -> Result<(), Error> {
    check(a, b, out)?;
    for i in 0..out.len() {
        let sa = ((a[i] as i64 - p.a_zero_point as i64) * (1 << LEFT_SHIFT)) as i32;
        let sb = ((b[i] as i64 - p.b_zero_point as i64) * (1 << LEFT_SHIFT)) as i32;
        let ra = exact::multiply_by_quantized_multiplier(sa, p.a_requant.0, p.a_requant.1) as i64;
        let rb = exact::multiply_by_quantized_multiplier(sb, p.b_requant.0, p.b_requant.1) as i64;
        let sum = (ra + rb).clamp(i32::MIN as i64, i32::MAX as i64) as i32;
        let r = exact::multiply_by_quantized_multiplier(sum, p.out_requant.0, p.out_requant.1) as i64;
        out[i] = (r + p.out_zero_point as i64).clamp(-128, 127) as i8;
    }
    Ok(())
}
