//! Element-wise addition of two tensors of different scales, as TFLite's
//! int8 ADD: both inputs are shifted left for headroom (20 bits for int8,
//! [`Add::left_shift`]), rescaled to a common scale (twice the larger input
//! scale), summed, and the sum requantized to the output scale. Inputs
//! outside the activations' range count as its nearest end.

use super::mac::{self, Mac, Tabulated};
use super::ActivationBits;
use crate::error::Error;
use crate::quant::{reference as exact, Requantizer};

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
    /// `2 · max scale / (2^left_shift · out_scale)` as `(multiplier, shift)`.
    pub out_requant: (i32, i32),
    /// The activations' width (inputs and output).
    pub activations: ActivationBits,
}

fn check(a: &[i16], b: &[i16], out: &[i16]) -> Result<(), Error> {
    if a.len() == b.len() && a.len() == out.len() {
        Ok(())
    } else {
        Err(Error::Shape)
    }
}

impl Add {
    /// Headroom bits (TFLite's `left_shift`): 20 for int8, as TFLite, and one
    /// fewer per extra bit, so that `(x − z) · 2^left_shift` stays within
    /// `2^28` for every width.
    pub const fn left_shift(bits: ActivationBits) -> u32 {
        28 - bits.bits()
    }

    /// `(x − z) · 2^left_shift` for an input `x` clamped to the activations:
    /// what each input's rescaling multiplies (within `2^28`).
    #[inline(always)]
    fn shifted(&self, zero_point: i32, x: i16) -> i32 {
        let bits = self.activations;
        bits.clamp(x as i32)
            .wrapping_sub(zero_point)
            .wrapping_shl(Self::left_shift(bits))
    }

    /// One input's rescaling: `M · ((x − z) · 2^left_shift)`.
    #[inline(always)]
    fn rescale(&self, r: &Requantizer, zero_point: i32, x: i16) -> i32 {
        r.apply(self.shifted(zero_point, x))
    }

    /// Largest `|M · ((x − z) · 2^left_shift)|` over inputs `x`: one
    /// input's rescaled term. The requantization is monotone in `x`, so the
    /// extreme inputs bound it.
    pub fn rescaled_bound(&self, zero_point: i32, (multiplier, shift): (i32, i32)) -> u32 {
        let r = Requantizer::new(multiplier, shift);
        let bits = self.activations;
        let at = |x: i32| {
            r.apply(
                ((x as i64 - zero_point as i64) << Self::left_shift(bits)).clamp(i32::MIN as i64, i32::MAX as i64)
                    as i32,
            )
        };
        at(bits.min()).unsigned_abs().max(at(bits.max()).unsigned_abs())
    }

    /// Whether the sum of the two rescaled inputs fits an `i32` for every
    /// pair of inputs, and both input zero points are inside the activations'
    /// magnitude (TFLite keeps the input multipliers below 1/2 so that it
    /// does; a parsed blob always does, `Weights::parse` checks it).
    pub fn fits(&self) -> bool {
        let magnitude = self.activations.magnitude();
        let worst = self.rescaled_bound(self.a_zero_point, self.a_requant) as u64
            + self.rescaled_bound(self.b_zero_point, self.b_requant) as u64;
        worst <= i32::MAX as u64
            && self.a_zero_point.unsigned_abs() <= magnitude
            && self.b_zero_point.unsigned_abs() <= magnitude
    }
}

/// Elements per pass of a wide addition (256 bytes of stack).
const CHUNK: usize = 64;

/// Fast path. An int8 input has only 256 values, so each input's rescaling
/// is tabulated once (256 `i32`s per input, on the stack), leaving one table
/// look-up per input and one requantization per element (eight at a time
/// with AVX2 on the host, [`mac::with_vector_extensions`]). Wider inputs
/// are rescaled element by element (two tables of 4096 entries would be
/// 32 KiB of stack).
pub fn add(p: &Add, a: &[i16], b: &[i16], out: &mut [i16]) -> Result<(), Error> {
    check(a, b, out)?;
    if !p.fits() {
        return Err(Error::Overflow);
    }
    let (ra, rb) = (
        Requantizer::new(p.a_requant.0, p.a_requant.1),
        Requantizer::new(p.b_requant.0, p.b_requant.1),
    );
    let sum = Requantizer::new(p.out_requant.0, p.out_requant.1);
    if p.activations != ActivationBits::INT8 {
        add_wide(p, [&ra, &rb, &sum], a, b, out);
        return Ok(());
    }
    let table = |r: &Requantizer, zero_point: i32| -> [i32; 256] {
        core::array::from_fn(|i| p.rescale(r, zero_point, i as i16 - 128))
    };
    let tabulated = Tabulated::new(
        table(&ra, p.a_zero_point),
        table(&rb, p.b_zero_point),
        sum,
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

/// The addition of inputs wider than int8, a chunk at a time and one
/// requantization per pass, so that each pass keeps its parameters in
/// registers (one pass over all three spilled on the Cortex-M7: 113
/// instructions per element). With right shifts only, as every blob's, no
/// value reaches `i32::MIN`: each rescaled input is within `2^28 · M` and
/// their sum within `i32::MAX` ([`Add::fits`]), so
/// [`Requantizer::apply_without_left_shift`] gives what [`Requantizer::apply`]
/// gives; other shifts take the general one.
fn add_wide(p: &Add, [ra, rb, sum]: [&Requantizer; 3], a: &[i16], b: &[i16], out: &mut [i16]) {
    let (min, max) = (p.activations.min(), p.activations.max());
    let (za, zb) = (p.a_zero_point, p.b_zero_point);
    let mut sums = [0i32; CHUNK];
    let chunks = a.chunks(CHUNK).zip(b.chunks(CHUNK)).zip(out.chunks_mut(CHUNK));
    if [ra, rb, sum].iter().all(|r| !r.shifts_left()) {
        for ((a, b), out) in chunks {
            for (s, &x) in sums.iter_mut().zip(a) {
                *s = ra.apply_without_left_shift(p.shifted(za, x));
            }
            for (s, &y) in sums.iter_mut().zip(b) {
                *s = s.saturating_add(rb.apply_without_left_shift(p.shifted(zb, y)));
            }
            for (o, &s) in out.iter_mut().zip(&sums) {
                *o = p
                    .activations
                    .clamp(sum.apply_without_left_shift(s).saturating_add(p.out_zero_point))
                    as i16;
            }
        }
        return;
    }
    for ((a, b), out) in chunks {
        for (s, &x) in sums.iter_mut().zip(a) {
            *s = p.rescale(ra, za, x);
        }
        for (s, &y) in sums.iter_mut().zip(b) {
            *s = s.saturating_add(p.rescale(rb, zb, y));
        }
        for (o, &s) in out.iter_mut().zip(&sums) {
            *o = sum.to_activation(s, p.out_zero_point, min, max);
        }
    }
}

/// [`Mac::add_tabulated`] as a [`mac::Kernel`].
struct Fast<'t, 'a, 'o> {
    t: &'t Tabulated,
    a: &'a [i16],
    b: &'a [i16],
    out: &'o mut [i16],
}

impl mac::Kernel for Fast<'_, '_, '_> {
    type Output = ();
    #[inline(always)]
    fn run<M: Mac>(self) {
        M::add_tabulated(self.t, self.a, self.b, self.out)
    }
}

/// Reference: the same steps from the exact requantization, in `i64`.
pub fn add_reference(p: &Add, a: &[i16], b: &[i16], out: &mut [i16]) -> Result<(), Error> {
    check(a, b, out)?;
    let bits = p.activations;
    let (min, max) = (bits.min() as i64, bits.max() as i64);
    let shift = 1i64 << Add::left_shift(bits);
    for i in 0..out.len() {
        let sa = ((a[i] as i64).clamp(min, max) - p.a_zero_point as i64) * shift;
        let sb = ((b[i] as i64).clamp(min, max) - p.b_zero_point as i64) * shift;
        let ra = exact::multiply_by_quantized_multiplier(sa as i32, p.a_requant.0, p.a_requant.1) as i64;
        let rb = exact::multiply_by_quantized_multiplier(sb as i32, p.b_requant.0, p.b_requant.1) as i64;
        let sum = (ra + rb).clamp(i32::MIN as i64, i32::MAX as i64) as i32;
        let r = exact::multiply_by_quantized_multiplier(sum, p.out_requant.0, p.out_requant.1) as i64;
        out[i] = (r + p.out_zero_point as i64).clamp(min, max) as i16;
    }
    Ok(())
}
