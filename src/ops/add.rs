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

    /// Whether the sum of the two rescaled inputs stays within `[-2^30,
    /// 2^30)` for every pair of inputs (it always fits an `i32` once
    /// [`Add::fits`]): then it, and each rescaled input, can be requantized
    /// doubled ([`Requantizer::apply_doubled`]), which the wide addition
    /// does in one pass. Each input's `(x − z) · 2^left_shift` is within
    /// `2^28` by construction.
    pub fn sums_below_half_range(&self) -> bool {
        let worst = self.rescaled_bound(self.a_zero_point, self.a_requant) as u64
            + self.rescaled_bound(self.b_zero_point, self.b_requant) as u64;
        worst < 1 << 30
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
    let requantizers = requantizers_of(p)?;
    if p.activations == ActivationBits::INT8 {
        add_tabulated(p, requantizers, Operands::Apart(a, b, out));
    } else {
        run_wide(p, &requantizers, Operands::Apart(a, b, out));
    }
    Ok(())
}

/// [`add`] writing the sum over its first input: the same outputs, for one
/// tensor's memory instead of two. Each output reads only its own two
/// elements, and a chunk's sums are all formed before any is written, so a
/// wide addition runs over the chunk in place; the int8 one copies each
/// chunk of the first input aside (on the stack) first.
pub fn add_over_first(p: &Add, first: &mut [i16], b: &[i16]) -> Result<(), Error> {
    check(first, b, first)?;
    let requantizers = requantizers_of(p)?;
    if p.activations == ActivationBits::INT8 {
        add_tabulated(p, requantizers, Operands::OverFirst(first, b));
    } else {
        run_wide(p, &requantizers, Operands::OverFirst(first, b));
    }
    Ok(())
}

/// The requantizers of `a`, `b` and the sum; [`Error::Overflow`] if the sum
/// could wrap ([`Add::fits`]).
fn requantizers_of(p: &Add) -> Result<[Requantizer; 3], Error> {
    if !p.fits() {
        return Err(Error::Overflow);
    }
    Ok([p.a_requant, p.b_requant, p.out_requant].map(|(multiplier, shift)| Requantizer::new(multiplier, shift)))
}

/// The int8 addition through each input's tabulated rescaling (over the
/// first input: a chunk of it copied aside on the stack, then summed back
/// over itself). Never inlined: its tables (2 KiB) are on the stack only
/// while it runs, and not at all for wider activations.
#[inline(never)]
fn add_tabulated(p: &Add, [ra, rb, sum]: [Requantizer; 3], operands: Operands<'_, '_>) {
    let table = |r: &Requantizer, zero_point: i32| -> [i32; 256] {
        core::array::from_fn(|i| p.rescale(r, zero_point, i as i16 - 128))
    };
    let t = Tabulated::new(
        table(&ra, p.a_zero_point),
        table(&rb, p.b_zero_point),
        sum,
        p.out_zero_point,
    );
    match operands {
        Operands::Apart(a, b, out) => mac::with_vector_extensions(Fast { t: &t, a, b, out }),
        Operands::OverFirst(first, b) => {
            let mut copy = [0i16; CHUNK];
            for (out, b) in first.chunks_mut(CHUNK).zip(b.chunks(CHUNK)) {
                let Some(a) = copy.get_mut(..out.len()) else {
                    continue;
                };
                a.copy_from_slice(out);
                mac::with_vector_extensions(Fast { t: &t, a, b, out });
            }
        }
    }
}

/// The tensors of an addition: `a`, `b` and the output apart, or the
/// output over `a`.
enum Operands<'a, 'o> {
    Apart(&'a [i16], &'a [i16], &'o mut [i16]),
    OverFirst(&'o mut [i16], &'a [i16]),
}

/// [`add_wide`], compiled for the host's vector extension
/// ([`mac::with_vector_extensions`]: its passes vectorize with AVX2) and
/// once for every caller.
#[inline(never)]
fn run_wide(p: &Add, [ra, rb, sum]: &[Requantizer; 3], operands: Operands<'_, '_>) {
    mac::with_vector_extensions(Wide {
        p,
        requantizers: [ra, rb, sum],
        operands,
    });
}

/// [`add_wide`] as a [`mac::Kernel`].
struct Wide<'p, 'r, 'a, 'o> {
    p: &'p Add,
    requantizers: [&'r Requantizer; 3],
    operands: Operands<'a, 'o>,
}

impl mac::Kernel for Wide<'_, '_, '_, '_> {
    type Output = ();
    #[inline(always)]
    fn run<M: Mac>(self) {
        add_wide(self.p, self.requantizers, self.operands)
    }
}

/// The addition of inputs wider than int8. Where every sum stays within
/// half the `i32` range ([`Add::sums_below_half_range`], the shipped
/// blob's three) in one pass, each requantization on its doubled input
/// ([`Requantizer::apply_doubled`]); else a chunk at a time and one
/// requantization per pass, so that each pass keeps its parameters in
/// registers (one pass over all three spilled on the Cortex-M7: 113
/// instructions per element). With right shifts only, as every blob's, no
/// value reaches `i32::MIN`: each rescaled input is within `2^28 · M` and
/// their sum within `i32::MAX` ([`Add::fits`]), so
/// [`Requantizer::apply_without_left_shift`] gives what [`Requantizer::apply`]
/// gives; other shifts take the general one.
#[inline(always)]
fn add_wide(p: &Add, requantizers: [&Requantizer; 3], operands: Operands<'_, '_>) {
    if p.sums_below_half_range() && requantizers.iter().all(|r| r.takes_doubled()) {
        if p.activations == ActivationBits::MAX_WIDTH {
            add_doubled::<true>(p, requantizers, operands);
        } else {
            add_doubled::<false>(p, requantizers, operands);
        }
        return;
    }
    let right_shifts_only = requantizers.iter().all(|r| !r.shifts_left());
    let mut sums = [0i32; CHUNK];
    match (operands, right_shifts_only) {
        (Operands::Apart(a, b, out), true) => {
            for ((a, b), out) in a.chunks(CHUNK).zip(b.chunks(CHUNK)).zip(out.chunks_mut(CHUNK)) {
                wide_chunk::<true>(p, requantizers, &mut sums, a, b);
                wide_outputs::<true>(p, requantizers[2], &sums, out);
            }
        }
        (Operands::Apart(a, b, out), false) => {
            for ((a, b), out) in a.chunks(CHUNK).zip(b.chunks(CHUNK)).zip(out.chunks_mut(CHUNK)) {
                wide_chunk::<false>(p, requantizers, &mut sums, a, b);
                wide_outputs::<false>(p, requantizers[2], &sums, out);
            }
        }
        (Operands::OverFirst(first, b), true) => {
            for (chunk, b) in first.chunks_mut(CHUNK).zip(b.chunks(CHUNK)) {
                wide_chunk::<true>(p, requantizers, &mut sums, chunk, b);
                wide_outputs::<true>(p, requantizers[2], &sums, chunk);
            }
        }
        (Operands::OverFirst(first, b), false) => {
            for (chunk, b) in first.chunks_mut(CHUNK).zip(b.chunks(CHUNK)) {
                wide_chunk::<false>(p, requantizers, &mut sums, chunk, b);
                wide_outputs::<false>(p, requantizers[2], &sums, chunk);
            }
        }
    }
}

/// The wide addition whose sums stay below half range
/// ([`Add::sums_below_half_range`]), in one pass, each requantization on
/// its doubled input ([`crate::quant::Doubled`], decoded once: read
/// through `&Requantizer` in the loop, its fields were loaded again for
/// every element, 75 instructions each on the Cortex-M7). Each output
/// reads only its own two inputs, so over the first input it is written
/// where that input was read. `FULL`: the activations are the whole `i16`,
/// so no input needs clamping and the output's clamp is a saturation.
#[inline(always)]
fn add_doubled<const FULL: bool>(p: &Add, [ra, rb, sum]: [&Requantizer; 3], operands: Operands<'_, '_>) {
    let (da, db, ds) = (ra.doubled(), rb.doubled(), sum.doubled());
    let bits = p.activations;
    let shift = Add::left_shift(bits) + 1;
    let (za, zb, zo) = (
        p.a_zero_point.wrapping_shl(shift),
        p.b_zero_point.wrapping_shl(shift),
        p.out_zero_point,
    );
    let (min, max) = if FULL {
        (i16::MIN as i32, i16::MAX as i32)
    } else {
        (bits.min(), bits.max())
    };
    // `((x − z) · 2^left_shift) · 2`, within 2^29 for any clamped x.
    let doubled = move |x: i16, z: i32| {
        let x = if FULL { x as i32 } else { (x as i32).max(min).min(max) };
        x.wrapping_shl(shift).wrapping_sub(z)
    };
    let one = move |x: i16, y: i16| -> i16 {
        let s = da.apply(doubled(x, za)).wrapping_add(db.apply(doubled(y, zb)));
        ds.apply(s.wrapping_shl(1)).saturating_add(zo).max(min).min(max) as i16
    };
    match operands {
        Operands::Apart(a, b, out) => {
            for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
                *o = one(x, y);
            }
        }
        Operands::OverFirst(first, b) => {
            for (o, &y) in first.iter_mut().zip(b) {
                *o = one(*o, y);
            }
        }
    }
}

/// The rescaled sums of one chunk of a wide addition, a pass per input;
/// `RIGHT`: every requantization shifts right only ([`add_wide`]).
#[inline(always)]
fn wide_chunk<const RIGHT: bool>(
    p: &Add,
    [ra, rb, _]: [&Requantizer; 3],
    sums: &mut [i32; CHUNK],
    a: &[i16],
    b: &[i16],
) {
    let (za, zb) = (p.a_zero_point, p.b_zero_point);
    for (s, &x) in sums.iter_mut().zip(a) {
        *s = if RIGHT {
            ra.apply_without_left_shift(p.shifted(za, x))
        } else {
            p.rescale(ra, za, x)
        };
    }
    for (s, &y) in sums.iter_mut().zip(b) {
        let rescaled = if RIGHT {
            rb.apply_without_left_shift(p.shifted(zb, y))
        } else {
            p.rescale(rb, zb, y)
        };
        *s = s.saturating_add(rescaled);
    }
}

/// One chunk's outputs from its sums.
#[inline(always)]
fn wide_outputs<const RIGHT: bool>(p: &Add, sum: &Requantizer, sums: &[i32; CHUNK], out: &mut [i16]) {
    let (min, max) = (p.activations.min(), p.activations.max());
    for (o, &s) in out.iter_mut().zip(sums) {
        *o = if RIGHT {
            p.activations
                .clamp(sum.apply_without_left_shift(s).saturating_add(p.out_zero_point)) as i16
        } else {
            sum.to_activation(s, p.out_zero_point, min, max)
        };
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
