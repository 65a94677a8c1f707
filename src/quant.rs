//! Requantization with gemmlowp's rounding, as TFLite's int8 kernels use it.
//!
//! A real multiplier `M` (for a conv: `in_scale · w_scale / out_scale`) is
//! stored as a Q31 `multiplier` in `[2^30, 2^31)` and a power-of-two `shift`
//! with `M ≈ multiplier · 2^(shift - 31)`. Applying it is two integer steps,
//! each rounding explicitly:
//!
//! 1. [`saturating_rounding_doubling_high_mul`]: `round(a·b / 2^31)`, ties
//!    towards +∞, saturating the single overflow case `MIN · MIN`;
//! 2. [`rounding_divide_by_pot`]: `round(x / 2^e)`, ties away from zero.
//!
//! The functions use only `i32`/`i64` arithmetic, so results are the same on
//! every target. [`reference`](mod@reference) computes the same values from their exact
//! rational definitions in `i128`, for the tests.

/// Smallest shift a layer may use (a right shift by 31).
pub const MIN_SHIFT: i32 = -31;
/// Largest shift a layer may use (a left shift by 30).
pub const MAX_SHIFT: i32 = 30;

/// `round(a·b / 2^31)` with ties towards +∞; `MIN · MIN` saturates to `MAX`.
///
/// gemmlowp writes it as `(ab + nudge) / 2^31` with a sign-dependent nudge
/// and a division that truncates towards zero; for every `ab` that equals
/// `(ab + 2^30) >> 31` (an arithmetic shift, i.e. `floor(ab / 2^31 + 1/2)`),
/// which is one multiply-long, an add and a shift on a 32-bit core.
#[inline(always)]
pub fn saturating_rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
    if a == i32::MIN && b == i32::MIN {
        return i32::MAX;
    }
    rounding_doubling_high_mul(a, b)
}

/// [`saturating_rounding_doubling_high_mul`] where `MIN · MIN` cannot occur.
#[inline(always)]
fn rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
    ((a as i64 * b as i64 + (1 << 30)) >> 31) as i32
}

/// `round(x / 2^exponent)` with ties away from zero, for `exponent` in `0..=31`
/// (larger exponents are taken as 31).
#[inline]
pub fn rounding_divide_by_pot(x: i32, exponent: u32) -> i32 {
    let exponent = exponent.min(31);
    let mask = ((1i64 << exponent) - 1) as i32;
    let remainder = x & mask;
    let threshold = (mask >> 1) + i32::from(x < 0);
    (x >> exponent) + i32::from(remainder > threshold)
}

/// `x · multiplier · 2^(shift - 31)`, rounded as TFLite does: a left shift
/// (saturating) for positive `shift`, then the high multiply, then a rounding
/// right shift for negative `shift`.
pub fn multiply_by_quantized_multiplier(x: i32, multiplier: i32, shift: i32) -> i32 {
    Requantizer::new(multiplier, shift).apply(x)
}

/// An accumulator requantized to an activation: `zero_point + M·acc`, clamped to `[min, max]`.
pub fn requantize(acc: i32, multiplier: i32, shift: i32, zero_point: i32, min: i32, max: i32) -> i16 {
    Requantizer::new(multiplier, shift).to_activation(acc, zero_point, min, max)
}

/// How many bits the activations carry: each is an `i16` in
/// `[-2^(bits-1), 2^(bits-1) - 1]`, every op clamping its output there
/// (TFLite's `activation_min`/`activation_max`). From 8 (int8) to 16 (all
/// of the `i16`). Up to 13 bits the worst-case accumulator of the spec
/// (8192 · 127 · 432 ≈ 4.5e8) stays far inside `i32` whatever the
/// weights; above, a convolution fits only if its weights are small enough
/// ([`accumulation_fits`], checked per channel when a blob is parsed and
/// by the quantizer before it writes one). Above 13 bits
/// the attention's logits are summed in `i64` and shifted right, and so is
/// its gate's product ([`crate::ops::attention::logit_shift`],
/// [`crate::ops::attention::gate_shift`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ActivationBits(u8);

impl ActivationBits {
    /// TFLite's int8.
    pub const INT8: Self = Self(8);
    /// 12 bits: what the shipped model runs.
    pub const INT12: Self = Self(12);
    /// Fewest bits.
    pub const MIN: u8 = 8;
    /// Most bits: a whole `i16`.
    pub const MAX: u8 = 16;
    /// The widest activations, [`Self::MAX`] bits: what compile-time bounds assume.
    pub const MAX_WIDTH: Self = Self(Self::MAX);

    /// `bits` if it is from [`Self::MIN`] to [`Self::MAX`].
    pub const fn new(bits: u8) -> Option<Self> {
        if bits >= Self::MIN && bits <= Self::MAX {
            Some(Self(bits))
        } else {
            None
        }
    }

    /// The number of bits.
    pub const fn bits(self) -> u32 {
        self.0 as u32
    }

    /// The lowest value, `-2^(bits-1)`.
    pub const fn min(self) -> i32 {
        -(1 << (self.0 - 1))
    }

    /// The highest value, `2^(bits-1) - 1`.
    pub const fn max(self) -> i32 {
        (1 << (self.0 - 1)) - 1
    }

    /// `2^(bits-1)`: no value is larger in magnitude.
    pub const fn magnitude(self) -> u32 {
        1 << (self.0 - 1)
    }

    /// How many values there are, `2^bits`.
    pub const fn levels(self) -> usize {
        1 << self.0
    }

    /// Whether `value` is one of the activations.
    pub const fn holds(self, value: i32) -> bool {
        value >= self.min() && value <= self.max()
    }

    /// `value` clamped to the activations.
    #[inline(always)]
    pub const fn clamp(self, value: i32) -> i32 {
        if value < self.min() {
            self.min()
        } else if value > self.max() {
            self.max()
        } else {
            value
        }
    }

    /// Whether every value of `values` is one of the activations: their
    /// least and greatest are. A fold without an early exit, which the
    /// compiler vectorizes: `all` over the values one by one was a third of
    /// `conv::conv2d`'s time on `dec1a`'s input (host, `benches/inference.rs`).
    pub fn holds_all(self, values: &[i16]) -> bool {
        let (least, greatest) = values
            .iter()
            .fold((i16::MAX, i16::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
        values.is_empty() || (self.holds(least as i32) && self.holds(greatest as i32))
    }

    /// The lower clamp of an output: the zero point after a ReLU, else the lowest value.
    pub fn output_min(self, relu: bool, zero_point: i32) -> i32 {
        if relu {
            zero_point.clamp(self.min(), self.max())
        } else {
            self.min()
        }
    }
}

impl Default for ActivationBits {
    fn default() -> Self {
        Self::INT8
    }
}

/// Whether a multiplier and shift are in TFLite's range: the multiplier 0
/// or in `[2^30, 2^31)` (a normalized Q31 mantissa), the shift in
/// `MIN_SHIFT..=MAX_SHIFT`. [`Requantizer`] computes any `i32` exactly; the
/// range is what every writer of a correct blob produces, so anything else
/// is damage.
pub const fn valid_multiplier(multiplier: i32, shift: i32) -> bool {
    (multiplier == 0 || multiplier >= 1 << 30) && shift >= MIN_SHIFT && shift <= MAX_SHIFT
}

/// Whether an `i32` accumulation `bias + Σ w·(x − z)` over inputs `x` of
/// `bits` ([`ActivationBits`]; `m = 2^(bits-1)`) can never leave `i32`,
/// whatever the inputs and whatever order the fast kernels sum in:
/// `|bias| + Σ|w| · (m + |z|) <= i32::MAX`.
///
/// The bound covers the exact sum (`|x − z| <= m + |z|`) and the partial
/// sums of the zero-point-folded form the kernels use, `(bias − z·Σw) + Σ w·x`
/// (`|z·Σw| <= |z|·Σ|w|`, `|Σ w·x| <= m·Σ|w|`), so every add the kernels
/// make (all `wrapping_*`, to link without a panic path) never wraps.
pub const fn accumulation_fits(bias: i32, abs_weight_sum: u64, zero_point: i32, bits: ActivationBits) -> bool {
    accumulation_bound(bias, abs_weight_sum, zero_point, bits) <= i32::MAX as u128
}

/// The bound of [`accumulation_fits`]: `|bias| + Σ|w| · (m + |z|)`, the
/// largest magnitude the accumulation can reach. Below `2^30` it may also be
/// doubled within `i32`, which the Cortex-M7's shortest requantization
/// needs ([`crate::ops::mac::Pair::with_sums_below_half_range`]).
pub const fn accumulation_bound(bias: i32, abs_weight_sum: u64, zero_point: i32, bits: ActivationBits) -> u128 {
    let per_weight = bits.magnitude() as u64 + (zero_point as i64).unsigned_abs();
    (bias as i64).unsigned_abs() as u128 + abs_weight_sum as u128 * per_weight as u128
}

/// How an op stores its weights, for [`first_overflowing_channel`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightBytes {
    /// One `i8` per weight (the head).
    I8,
    /// One little-endian `i16` per int8 weight (the convolutions, blob format 2).
    I16,
}

/// The first output channel whose worst-case accumulation does not fit an
/// `i32` ([`accumulation_fits`]): `weights` holds one row of `depth` weights
/// per channel, `bias` one little-endian `i32` per channel. The one check
/// behind `Weights::parse` and the ops' own refusals.
pub fn first_overflowing_channel(
    weights: &[u8],
    layout: WeightBytes,
    depth: usize,
    bias: &[u8],
    zero_point: i32,
    bits: ActivationBits,
) -> Option<usize> {
    channel_bounds(weights, layout, depth, bias, zero_point, bits).position(|bound| bound > i32::MAX as u128)
}

/// An accumulation bound below this ([`largest_accumulation_bound`]) can
/// be doubled within `i32`: the promise
/// [`crate::ops::mac::Pair::with_sums_below_half_range`] takes, and what
/// [`Doubled`] requantizes exactly.
pub const HALF_RANGE: u128 = 1 << 30;

/// The largest output channel's [`accumulation_bound`] (0 for none).
/// Arguments as [`first_overflowing_channel`]'s.
pub fn largest_accumulation_bound(
    weights: &[u8],
    layout: WeightBytes,
    depth: usize,
    bias: &[u8],
    zero_point: i32,
    bits: ActivationBits,
) -> u128 {
    channel_bounds(weights, layout, depth, bias, zero_point, bits)
        .max()
        .unwrap_or(0)
}

/// Each output channel's [`accumulation_bound`], in order.
fn channel_bounds<'w>(
    weights: &'w [u8],
    layout: WeightBytes,
    depth: usize,
    bias: &'w [u8],
    zero_point: i32,
    bits: ActivationBits,
) -> impl Iterator<Item = u128> + 'w {
    let width = match layout {
        WeightBytes::I8 => 1,
        WeightBytes::I16 => 2,
    };
    weights
        .chunks((depth * width).max(1))
        .zip(bias.chunks_exact(4))
        .map(move |(row, b)| {
            let abs_sum: u64 = row
                .chunks_exact(width)
                .map(|v| match *v {
                    [a, b] => i16::from_le_bytes([a, b]).unsigned_abs() as u64,
                    [a] => (a as i8).unsigned_abs() as u64,
                    _ => 0,
                })
                .sum();
            let bias = match *b {
                [a, b, c, d] => i32::from_le_bytes([a, b, c, d]),
                _ => i32::MAX,
            };
            accumulation_bound(bias, abs_sum, zero_point, bits)
        })
}

/// [`multiply_by_quantized_multiplier`] with its shift decoded once, for
/// kernels that apply one multiplier to many accumulators (a convolution's
/// output channel): the same results, without re-deriving the shifts and
/// masks for every output.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Requantizer {
    multiplier: i32,
    left: u32,
    right: u32,
    mask: i32,
}

impl Requantizer {
    /// Decodes `(multiplier, shift)`; the shift is clamped to `MIN_SHIFT..=MAX_SHIFT`.
    pub const fn new(multiplier: i32, shift: i32) -> Self {
        let shift = if shift < MIN_SHIFT {
            MIN_SHIFT
        } else if shift > MAX_SHIFT {
            MAX_SHIFT
        } else {
            shift
        };
        let left = if shift > 0 { shift as u32 } else { 0 };
        let right = if shift < 0 { (-shift) as u32 } else { 0 };
        Self {
            multiplier,
            left,
            right,
            mask: ((1i64 << right) - 1) as i32,
        }
    }

    /// `x · multiplier · 2^(shift - 31)`, exactly as [`multiply_by_quantized_multiplier`].
    #[inline(always)]
    pub fn apply(&self, x: i32) -> i32 {
        let shifted = if self.left == 0 {
            x
        } else {
            ((x as i64) << self.left).clamp(i32::MIN as i64, i32::MAX as i64) as i32
        };
        self.round_right(saturating_rounding_doubling_high_mul(shifted, self.multiplier))
    }

    /// Whether the shift is a left shift (every blob's requantizations but
    /// the rare gain above one have none).
    pub const fn shifts_left(&self) -> bool {
        self.left != 0
    }

    /// [`Self::apply`] for a requantizer that does not [shift
    /// left](Self::shifts_left), and an `x` or a multiplier other than
    /// `i32::MIN`: the high multiply's one saturating case (`MIN · MIN`)
    /// cannot arise, so the result is the same without testing for it
    /// (what an addition's inner loop and the head's bins need).
    #[inline(always)]
    pub fn apply_without_left_shift(&self, x: i32) -> i32 {
        self.round_right(rounding_doubling_high_mul(x, self.multiplier))
    }

    /// Whether [`Self::apply_doubled`] applies: no left shift and a
    /// multiplier other than `i32::MIN`.
    pub const fn takes_doubled(&self) -> bool {
        self.left == 0 && self.right <= 31 && self.multiplier != i32::MIN
    }

    /// [`Self::apply`] of an `x` in `[-2^30, 2^30)` handed over doubled, for
    /// a requantizer that [takes it](Self::takes_doubled) ([`Doubled::apply`]).
    #[inline(always)]
    pub fn apply_doubled(&self, doubled: i32) -> i32 {
        self.doubled().apply(doubled)
    }

    /// The constants of [`Self::apply_doubled`], decoded once for a loop.
    pub const fn doubled(&self) -> Doubled {
        let rounds = self.right > 0;
        Doubled {
            multiplier: self.multiplier,
            half: if rounds { (self.mask >> 1) + 1 } else { 0 },
            negative: if rounds { -1 } else { 0 },
            right: self.right,
        }
    }

    /// The rounding right shift of [`Self::apply`] (ties away from zero).
    #[inline(always)]
    fn round_right(&self, high: i32) -> i32 {
        let remainder = high & self.mask;
        let threshold = (self.mask >> 1) + i32::from(high < 0);
        (high >> self.right) + i32::from(remainder > threshold)
    }

    /// `(multiplier, left shift, right shift, 2^right − 1)`, for vectorized kernels.
    pub const fn parts(&self) -> (i32, u32, u32, i32) {
        (self.multiplier, self.left, self.right, self.mask)
    }

    /// `zero_point + apply(acc)`, clamped to `[min, max]` (an activation's
    /// range, inside `i16`), as [`requantize`].
    #[inline(always)]
    pub fn to_activation(&self, acc: i32, zero_point: i32, min: i32, max: i32) -> i16 {
        // `max`/`min`, not `clamp`: no panic path for a caller's empty range.
        self.apply(acc).saturating_add(zero_point).max(min).min(max) as i16
    }
}

/// A [`Requantizer`] that [takes doubled inputs](Requantizer::takes_doubled),
/// decoded for [`Doubled::apply`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Doubled {
    multiplier: i32,
    /// `2^(r−1)`, 0 for no shift.
    half: i32,
    /// `−1` where there is a shift (the tie correction applies), else 0.
    negative: i32,
    right: u32,
}

impl Doubled {
    /// [`Requantizer::apply`] of an `x` in `[-2^30, 2^30)` handed over as
    /// `2x`: the high multiply `(x · m + 2^30) >> 31` is `(2x · m + 2^31) >>
    /// 32` (one `SMMULR` on the Cortex-M7), whose result `h` is within
    /// `2^30`, so the rounding shift by `r >= 1`, ties away from zero, is
    /// `(h + 2^(r−1) − (h < 0)) >> r`, with no remainder test and no
    /// overflow (by 0 it is `h`). Exactly [`Requantizer::apply`] there.
    #[inline(always)]
    pub fn apply(self, doubled: i32) -> i32 {
        let high = ((doubled as i64 * self.multiplier as i64 + (1 << 31)) >> 32) as i32;
        high.wrapping_add(self.half).wrapping_add((high >> 31) & self.negative) >> self.right
    }

    /// `(multiplier, half, negative, right)`: the constants of
    /// [`Self::apply`] as it uses them, for a vector path to broadcast.
    pub const fn parts(self) -> (i32, i32, i32, u32) {
        (self.multiplier, self.half, self.negative, self.right)
    }
}

/// The same functions from their exact definitions, in `i128`.
pub mod reference {
    /// Exact `floor(a·b / 2^31 + 1/2)`, saturated to `i32`.
    pub fn saturating_rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
        let ab = a as i128 * b as i128;
        let rounded = (ab + (1i128 << 30)).div_euclid(1i128 << 31);
        rounded.clamp(i32::MIN as i128, i32::MAX as i128) as i32
    }

    /// Exact `x / 2^e` rounded to nearest, ties away from zero.
    pub fn rounding_divide_by_pot(x: i32, exponent: u32) -> i32 {
        let e = exponent.min(31);
        if e == 0 {
            return x;
        }
        let magnitude = (x as i128).abs();
        let rounded = (magnitude + (1i128 << (e - 1))) >> e;
        (if x < 0 { -rounded } else { rounded }) as i32
    }

    /// [`super::multiply_by_quantized_multiplier`] composed from the exact parts.
    pub fn multiply_by_quantized_multiplier(x: i32, multiplier: i32, shift: i32) -> i32 {
        let shift = shift.clamp(super::MIN_SHIFT, super::MAX_SHIFT);
        let shifted = if shift > 0 {
            (x as i128 * (1i128 << shift)).clamp(i32::MIN as i128, i32::MAX as i128) as i32
        } else {
            x
        };
        let high = saturating_rounding_doubling_high_mul(shifted, multiplier);
        rounding_divide_by_pot(high, (-shift).max(0) as u32)
    }
}

/// Splits a positive real multiplier into a Q31 multiplier and a shift
/// (TFLite's `QuantizeMultiplier`). Host side only: it needs `f64` maths.
///
/// Returns `(0, 0)` for zero or tiny multipliers, and saturates very large
/// ones at the largest representable shift.
#[cfg(feature = "std")]
pub fn quantize_multiplier(real: f64) -> (i32, i32) {
    if real.is_nan() || real <= 0.0 || !real.is_finite() {
        return (0, 0);
    }
    let mut shift = real.log2().floor() as i32 + 1;
    let mut q = (real * 2f64.powi(31 - shift)).round() as i64;
    if q == 1 << 31 {
        q /= 2;
        shift += 1;
    }
    if shift < MIN_SHIFT {
        return (0, 0);
    }
    if shift > MAX_SHIFT {
        return (i32::MAX, MAX_SHIFT);
    }
    (q as i32, shift)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `holds_all` by its extremes equals the test of every value, on
    /// slices with one value just outside either end, at any place.
    #[test]
    fn holds_all_is_every_value_held() {
        for bits in [ActivationBits::INT8, ActivationBits::INT12] {
            let (min, max) = (bits.min() as i16, bits.max() as i16);
            let one_by_one = |values: &[i16]| values.iter().all(|&v| bits.holds(v as i32));
            assert!(bits.holds_all(&[]));
            for len in 1..40 {
                let inside: [i16; 40] = core::array::from_fn(|i| [min, max, 0, min + 1, max - 1][i % 5]);
                assert!(bits.holds_all(&inside[..len]));
                for at in 0..len {
                    for bad in [min - 1, max + 1, i16::MIN, i16::MAX] {
                        let mut values = inside;
                        values[at] = bad;
                        assert_eq!(bits.holds_all(&values[..len]), one_by_one(&values[..len]));
                        assert!(!bits.holds_all(&values[..len]), "{bad} at {at} of {len}");
                    }
                }
            }
        }
    }

    #[test]
    fn high_mul_edge_cases() {
        assert_eq!(saturating_rounding_doubling_high_mul(i32::MIN, i32::MIN), i32::MAX);
        assert_eq!(saturating_rounding_doubling_high_mul(i32::MAX, i32::MAX), i32::MAX - 1);
        assert_eq!(saturating_rounding_doubling_high_mul(i32::MIN, i32::MAX), i32::MIN + 1);
        // Exact halves: 1·2^30 / 2^31 = 0.5 rounds up, -0.5 rounds up to 0.
        assert_eq!(saturating_rounding_doubling_high_mul(1, 1 << 30), 1);
        assert_eq!(saturating_rounding_doubling_high_mul(-1, 1 << 30), 0);
        assert_eq!(saturating_rounding_doubling_high_mul(-3, 1 << 30), -1);
        assert_eq!(saturating_rounding_doubling_high_mul(0, i32::MIN), 0);
    }

    #[test]
    fn doubled_inputs_requantize_exactly_as_apply() {
        // Every multiplier class and right shift 0 to 31, over x in
        // [-2^30, 2^30): its ends, ties of every shift, and a spread.
        use rand::{rngs::SmallRng, Rng, SeedableRng};
        let mut rng = SmallRng::seed_from_u64(30);
        let mut next = move || rng.random::<u32>();
        let mut checked = 0;
        for shift in 0..=31 {
            for multiplier in [0, 1 << 30, (1 << 30) + 12345, i32::MAX - 1, i32::MAX] {
                let r = Requantizer::new(multiplier, -shift);
                assert!(r.takes_doubled());
                let mut xs = std::vec![-(1 << 30), (1 << 30) - 1, 0, 1, -1];
                xs.extend((0..200).map(|_| (next() as i32) >> 1 >> (next() % 31)));
                xs.extend([1i32 << shift.min(29), -(1i32 << shift.min(29))].map(|t| t.wrapping_add(next() as i32 % 3)));
                for x in xs {
                    assert_eq!(r.apply_doubled(2 * x), r.apply(x), "m {multiplier} shift {shift} x {x}");
                    checked += 1;
                }
            }
        }
        assert!(checked > 30_000);
        assert!(
            !Requantizer::new(1 << 30, 1).takes_doubled(),
            "a left shift takes the general path"
        );
        assert!(!Requantizer::new(i32::MIN, -1).takes_doubled());
    }

    #[test]
    fn divide_by_pot_edge_cases() {
        assert_eq!(rounding_divide_by_pot(5, 1), 3);
        assert_eq!(rounding_divide_by_pot(-5, 1), -3);
        assert_eq!(rounding_divide_by_pot(4, 1), 2);
        assert_eq!(rounding_divide_by_pot(-7, 2), -2);
        assert_eq!(rounding_divide_by_pot(i32::MIN, 31), -1);
        assert_eq!(rounding_divide_by_pot(i32::MAX, 31), 1);
        assert_eq!(rounding_divide_by_pot(i32::MAX, 0), i32::MAX);
        assert_eq!(rounding_divide_by_pot(i32::MIN, 0), i32::MIN);
    }

    #[test]
    fn fast_equals_reference_on_edges_and_random_values() {
        let edges = [
            i32::MIN,
            i32::MIN + 1,
            -(1 << 30),
            -3,
            -1,
            0,
            1,
            3,
            1 << 30,
            i32::MAX - 1,
            i32::MAX,
        ];
        for &a in &edges {
            for &b in &edges {
                assert_eq!(
                    saturating_rounding_doubling_high_mul(a, b),
                    reference::saturating_rounding_doubling_high_mul(a, b),
                    "{a} {b}"
                );
                for e in 0..=31 {
                    assert_eq!(rounding_divide_by_pot(a, e), reference::rounding_divide_by_pot(a, e));
                }
                for shift in [MIN_SHIFT, -20, -1, 0, 1, 7, MAX_SHIFT] {
                    assert_eq!(
                        multiply_by_quantized_multiplier(a, b, shift),
                        reference::multiply_by_quantized_multiplier(a, b, shift),
                        "{a} {b} {shift}"
                    );
                }
            }
        }
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..200_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let (x, m) = (state as i32, (state >> 32) as i32);
            let shift = (state >> 58) as i32 - 31;
            assert_eq!(
                multiply_by_quantized_multiplier(x, m, shift),
                reference::multiply_by_quantized_multiplier(x, m, shift)
            );
        }
    }

    #[cfg(feature = "std")]
    #[test]
    fn quantized_multiplier_round_trips() {
        for &real in &[1e-6, 0.0012, 0.25, 0.5, 0.75, 0.999_999_999_9, 1.0, 3.7, 1234.5] {
            let (m, s) = quantize_multiplier(real);
            assert!((1 << 30..=i32::MAX).contains(&m), "{real}: {m}");
            let back = m as f64 * 2f64.powi(s - 31);
            assert!((back / real - 1.0).abs() < 1e-9, "{real} -> {back}");
        }
        assert_eq!(quantize_multiplier(0.0), (0, 0));
        assert_eq!(quantize_multiplier(f64::NAN), (0, 0));
    }
}
