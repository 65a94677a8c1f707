//! Every fast op against its plain reference, on random shapes and values,
//! at activation widths from int8 to 13 bits.

use eomap::arch::{self, LayerKind, LAYERS};
use eomap::geometry::{CELLS, GRID};
use eomap::ops::{add, attention, cdf_head, conv, head, pool, upsample, ActivationBits, Layout};
use eomap::quant::quantize_multiplier;
use fixed::types::U5F3;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// `n` random activations over the whole of `bits`, its ends drawn often.
fn activations(rng: &mut SmallRng, n: usize, bits: ActivationBits) -> Vec<i16> {
    (0..n)
        .map(|_| match rng.random_range(0..8) {
            0 => bits.min() as i16,
            1 => bits.max() as i16,
            _ => rng.random_range(bits.min()..=bits.max()) as i16,
        })
        .collect()
}

/// int8, 12 bits, one between, 13 (the widest whose accumulators fit
/// whatever the weights), or the widest (the shipped width).
fn random_bits(rng: &mut SmallRng) -> ActivationBits {
    [
        ActivationBits::INT8,
        ActivationBits::new(10).unwrap(),
        ActivationBits::INT12,
        ActivationBits::new(13).unwrap(),
        ActivationBits::MAX_WIDTH,
    ][rng.random_range(0..5)]
}

/// A zero point anywhere in `bits`.
fn zero_point(rng: &mut SmallRng, bits: ActivationBits) -> i32 {
    rng.random_range(bits.min()..=bits.max())
}

fn requant_bytes(rng: &mut SmallRng, channels: usize, fan_in: usize) -> Vec<u8> {
    (0..channels)
        .flat_map(|_| {
            let real = rng.random_range(0.2..3.0) / (fan_in as f64 * 40.0);
            let (m, s) = quantize_multiplier(real);
            [m.to_le_bytes(), s.to_le_bytes()].concat()
        })
        .collect()
}

/// Random biases (small enough for any weights of the random tests) and
/// requantizations for `channels` outputs of `fan_in` inputs each.
fn bias_and_requant(rng: &mut SmallRng, channels: usize, fan_in: usize) -> (Vec<u8>, Vec<u8>) {
    let bias = (0..channels)
        .flat_map(|_| rng.random_range(-30_000i32..30_000).to_le_bytes())
        .collect();
    (bias, requant_bytes(rng, channels, fan_in))
}

/// The convolution's fast path and its reference on the same inputs (the
/// buffers start different, so an output either leaves unwritten shows).
fn fast_and_reference(p: &conv::Conv<'_>, inputs: &[Vec<i16>]) -> (Vec<i16>, Vec<i16>) {
    let refs: Vec<&[i16]> = inputs.iter().map(Vec::as_slice).collect();
    let len = p.out_channels * p.size * p.size;
    let (mut fast, mut slow) = (vec![0i16; len], vec![1i16; len]);
    conv::conv2d(p, &refs, &mut fast).unwrap();
    conv::conv2d_reference(p, &refs, &mut slow).unwrap();
    (fast, slow)
}

#[test]
fn conv_fast_equals_reference() {
    let mut rng = SmallRng::seed_from_u64(1);
    for case in 0..60 {
        let bits = random_bits(&mut rng);
        let size = [1, 2, 3, 5, 8, 16, 17, 32][rng.random_range(0..8)];
        let kernel = if rng.random_bool(0.2) { 1 } else { 3 };
        let dilation = [1, 1, 2, 4, 8][rng.random_range(0..5)];
        let parts: Vec<usize> = if rng.random_bool(0.3) {
            vec![rng.random_range(1..6), rng.random_range(1..6)]
        } else {
            vec![rng.random_range(1..9)]
        };
        let in_channels: usize = parts.iter().sum();
        // Whole eights too: the host's wide tile takes those.
        let out_channels = if rng.random_bool(0.3) {
            8 * rng.random_range(1..4)
        } else {
            rng.random_range(1..7)
        };
        let cells = size * size;
        let inputs: Vec<Vec<i16>> = parts.iter().map(|&c| activations(&mut rng, c * cells, bits)).collect();
        // Any i16 weights (int8 values come from blobs; the op is exact for
        // all), narrowed as the inputs widen to keep inside the accumulation bound.
        let weights: Vec<u8> = (0..out_channels * in_channels * kernel * kernel)
            .flat_map(|_| (rng.random::<i16>() >> (bits.bits() - 8)).to_le_bytes())
            .collect();
        let (bias, requant) = bias_and_requant(&mut rng, out_channels, in_channels * kernel * kernel);
        let input_layout = if rng.random_bool(0.3) {
            Layout::ChannelsFirst
        } else {
            Layout::ChannelsLast
        };
        let p = conv::Conv {
            in_channels,
            out_channels,
            size,
            kernel,
            dilation,
            input_layout,
            input_zero_point: zero_point(&mut rng, bits),
            output_zero_point: zero_point(&mut rng, bits),
            relu: rng.random_bool(0.5),
            activations: bits,
            upsampled: [false; 2],
            weights: &weights,
            bias: &bias,
            requant: &requant,
        };
        let (fast, slow) = fast_and_reference(&p, &inputs);
        assert_eq!(
            fast, slow,
            "case {case}: {size} k{kernel} d{dilation} {parts:?}->{out_channels}"
        );
        // Two inputs are their concatenation along channels.
        let joined: Vec<i16> = match input_layout {
            Layout::ChannelsFirst => inputs.concat(),
            Layout::ChannelsLast => (0..cells)
                .flat_map(|at| {
                    inputs
                        .iter()
                        .zip(&parts)
                        .flat_map(move |(t, &c)| t[at * c..(at + 1) * c].to_vec())
                })
                .collect(),
        };
        let mut concat = vec![0i16; out_channels * cells];
        conv::conv2d_reference(&p, &[&joined], &mut concat).unwrap();
        assert_eq!(fast, concat);
        // Outputs are not all clamped: the test is not vacuous.
        if case == 0 {
            assert!(fast.iter().any(|&v| v != fast[0]));
        }
    }
}

/// Every convolution shape of the spec (channels, size, dilation, a
/// concatenated second input, the channels-first raster), weights and inputs
/// over their full ranges: the fast path (on this target's layout and
/// multiply-accumulate) equals the reference.
#[test]
fn conv_fast_equals_reference_on_every_spec_layer() {
    let mut rng = SmallRng::seed_from_u64(11);
    for (index, l) in LAYERS.iter().enumerate().filter(|(_, l)| l.kind == LayerKind::Conv) {
        // The shipped width, and int8 on every third layer.
        let bits = if index % 3 == 0 {
            ActivationBits::INT8
        } else {
            ActivationBits::INT12
        };
        let cells = l.size * l.size;
        let parts: Vec<usize> = match l.inputs {
            [a, b] if b != eomap::arch::NONE => vec![LAYERS[a as usize].out_channels, LAYERS[b as usize].out_channels],
            _ => vec![l.in_channels],
        };
        // Inputs read through an upsampling hold a quarter of the cells.
        let upsampled = l.inputs.map(arch::is_upsampling);
        let inputs: Vec<Vec<i16>> = parts
            .iter()
            .zip(upsampled)
            .map(|(&c, up)| activations(&mut rng, c * if up { cells / 4 } else { cells }, bits))
            .collect();
        let weights: Vec<u8> = (0..l.weight_count())
            .flat_map(|_| (rng.random_range(-127..=127i16)).to_le_bytes())
            .collect();
        let bias: Vec<u8> = (0..l.out_channels)
            .flat_map(|_| rng.random_range(-100_000i32..100_000).to_le_bytes())
            .collect();
        let requant = requant_bytes(&mut rng, l.out_channels, l.in_channels * 9);
        let p = conv::Conv {
            in_channels: l.in_channels,
            out_channels: l.out_channels,
            size: l.size,
            kernel: l.kernel,
            dilation: l.dilation,
            input_layout: if index == 0 {
                Layout::ChannelsFirst
            } else {
                Layout::ChannelsLast
            },
            input_zero_point: zero_point(&mut rng, bits),
            output_zero_point: if l.relu { bits.min() } else { 0 },
            relu: l.relu,
            activations: bits,
            upsampled,
            weights: &weights,
            bias: &bias,
            requant: &requant,
        };
        let (fast, slow) = fast_and_reference(&p, &inputs);
        assert_eq!(fast, slow, "{}", l.name);
        let distinct: std::collections::BTreeSet<i16> = fast.iter().copied().collect();
        assert!(distinct.len() > 20, "{}: outputs nearly constant", l.name);
    }
}

/// Upsample the inputs `upsampled` marks (channels-last), as the spec's upsampling layer would.
fn materialize(inputs: &[Vec<i16>], parts: &[usize], upsampled: [bool; 2], half: usize) -> Vec<Vec<i16>> {
    inputs
        .iter()
        .zip(parts)
        .zip(upsampled)
        .map(|((t, &c), up)| {
            if !up {
                return t.clone();
            }
            let mut big = vec![0i16; 4 * t.len()];
            upsample::upsample_2x(c, half, t, &mut big).unwrap();
            big
        })
        .collect()
}

/// A convolution reading an input through an upsampling (the decoder's
/// fused resize) equals the upsampling written out, then the convolution:
/// fast path and reference, random shapes, padding, dilation, a second input.
#[test]
fn conv_through_an_upsampling_equals_upsample_then_conv() {
    let mut rng = SmallRng::seed_from_u64(12);
    for case in 0..60 {
        let bits = random_bits(&mut rng);
        let half = [1, 2, 3, 4, 8, 16, 32][rng.random_range(0..7)];
        let size = 2 * half;
        let kernel = if rng.random_bool(0.2) { 1 } else { 3 };
        let dilation = [1, 1, 1, 2, 4][rng.random_range(0..5)];
        let parts: Vec<usize> = if rng.random_bool(0.7) {
            vec![
                rng.random_range(1..6) * if rng.random_bool(0.5) { 4 } else { 1 },
                rng.random_range(1..6) * 4,
            ]
        } else {
            vec![rng.random_range(1..9)]
        };
        let upsampled = match parts.len() {
            1 => [true, false],
            _ => [[true, false], [false, true], [true, true]][rng.random_range(0..3)],
        };
        let in_channels: usize = parts.iter().sum();
        // Whole eights too: the host's wide tile takes those.
        let out_channels = if rng.random_bool(0.3) {
            8 * rng.random_range(1..4)
        } else {
            rng.random_range(1..7)
        };
        let cells = size * size;
        let inputs: Vec<Vec<i16>> = parts
            .iter()
            .zip(upsampled)
            .map(|(&c, up)| activations(&mut rng, c * if up { half * half } else { cells }, bits))
            .collect();
        let weights: Vec<u8> = (0..out_channels * in_channels * kernel * kernel)
            .flat_map(|_| rng.random_range(-127..=127i16).to_le_bytes())
            .collect();
        let (bias, requant) = bias_and_requant(&mut rng, out_channels, in_channels * kernel * kernel);
        let p = conv::Conv {
            in_channels,
            out_channels,
            size,
            kernel,
            dilation,
            input_layout: Layout::ChannelsLast,
            input_zero_point: zero_point(&mut rng, bits),
            output_zero_point: zero_point(&mut rng, bits),
            relu: rng.random_bool(0.5),
            activations: bits,
            upsampled,
            weights: &weights,
            bias: &bias,
            requant: &requant,
        };
        let (fast, slow) = fast_and_reference(&p, &inputs);
        let what = format!("case {case}: {size} k{kernel} d{dilation} {parts:?} {upsampled:?}->{out_channels}");
        assert_eq!(fast, slow, "{what}");
        let big = materialize(&inputs, &parts, upsampled, half);
        let big_refs: Vec<&[i16]> = big.iter().map(Vec::as_slice).collect();
        let mut written_out = vec![2i16; out_channels * cells];
        let plain = conv::Conv {
            upsampled: [false; 2],
            ..p
        };
        conv::conv2d_reference(&plain, &big_refs, &mut written_out).unwrap();
        assert_eq!(fast, written_out, "{what}");
        if case == 0 {
            assert!(fast.iter().any(|&v| v != fast[0]));
        }
    }
}

/// A convolution writing over its first input (the arena plan's in-place
/// layers) equals the reference into a tensor of its own: random sizes
/// (odd ones too), kernels, dilations up to beyond the size, a second input
/// read as it is or through an upsampling, kept rows or none.
#[test]
fn conv_over_first_equals_reference() {
    let mut rng = SmallRng::seed_from_u64(13);
    for case in 0..80 {
        let bits = random_bits(&mut rng);
        let upsampled_second = rng.random_bool(0.4);
        let half = [1, 2, 3, 4, 8, 16][rng.random_range(0..6)];
        let size = if upsampled_second {
            2 * half
        } else {
            [1, 2, 3, 5, 8, 17, 32][rng.random_range(0..7)]
        };
        let kernel = if rng.random_bool(0.2) { 1 } else { 3 };
        let dilation = [1, 1, 2, 4, 8][rng.random_range(0..5)];
        let out_channels = rng.random_range(1..9);
        let second_channels = if upsampled_second || rng.random_bool(0.4) {
            rng.random_range(1..6)
        } else {
            0
        };
        let cells = size * size;
        let second_cells = if upsampled_second { half * half } else { cells };
        let first = activations(&mut rng, out_channels * cells, bits);
        let second = activations(&mut rng, second_channels * second_cells, bits);
        let in_channels = out_channels + second_channels;
        let weights: Vec<u8> = (0..out_channels * in_channels * kernel * kernel)
            .flat_map(|_| rng.random_range(-127..=127i16).to_le_bytes())
            .collect();
        let (bias, requant) = bias_and_requant(&mut rng, out_channels, in_channels * kernel * kernel);
        let p = conv::Conv {
            in_channels,
            out_channels,
            size,
            kernel,
            dilation,
            input_layout: Layout::ChannelsLast,
            input_zero_point: zero_point(&mut rng, bits),
            output_zero_point: zero_point(&mut rng, bits),
            relu: rng.random_bool(0.5),
            activations: bits,
            upsampled: [false, upsampled_second],
            weights: &weights,
            bias: &bias,
            requant: &requant,
        };
        let inputs: Vec<&[i16]> = if second.is_empty() {
            vec![&first]
        } else {
            vec![&first, &second]
        };
        let mut expected = vec![1i16; out_channels * cells];
        conv::conv2d_reference(&p, &inputs, &mut expected).unwrap();
        let held_rows = kernel / 2 * dilation + 1;
        let mut held = vec![3i16; held_rows * size * out_channels];
        let mut kept = vec![
            0i16;
            if rng.random_bool(0.7) {
                kernel * size * second_channels
            } else {
                0
            }
        ];
        let mut over = first.clone();
        conv::conv2d_over_first(&p, &mut over, &second, &mut held, &mut kept).unwrap();
        let what =
            format!("case {case}: {size} k{kernel} d{dilation} {out_channels}+{second_channels} up {upsampled_second}");
        assert_eq!(over, expected, "{what}");
        // One held row short is refused, and the input is left as it was.
        let mut short = held.clone();
        short.pop();
        let mut untouched = first.clone();
        assert_eq!(
            conv::conv2d_over_first(&p, &mut untouched, &second, &mut short, &mut kept),
            Err(eomap::Error::Shape),
            "{what}"
        );
        assert_eq!(untouched, first);
        if case == 0 {
            assert!(over.iter().any(|&v| v != over[0]));
        }
    }
}

#[test]
fn conv_rejects_wrong_shapes() {
    let w = [0u8; 18];
    let b = [0u8; 4];
    let r = [0u8; 8];
    let p = conv::Conv {
        in_channels: 1,
        out_channels: 1,
        size: 4,
        kernel: 3,
        dilation: 1,
        input_layout: Layout::ChannelsLast,
        input_zero_point: 0,
        output_zero_point: 0,
        relu: false,
        activations: ActivationBits::INT8,
        upsampled: [false; 2],
        weights: &w,
        bias: &b,
        requant: &r,
    };
    let mut out = [0i16; 16];
    assert_eq!(conv::conv2d(&p, &[&[0i16; 15]], &mut out), Err(eomap::Error::Shape));
    assert_eq!(
        conv::conv2d(&p, &[&[0i16; 16]], &mut out[..8]),
        Err(eomap::Error::Shape)
    );
    // An upsampled input holds a quarter of the cells, channels-last, of an even side.
    let up = conv::Conv {
        upsampled: [true, false],
        ..p
    };
    assert_eq!(conv::conv2d(&up, &[&[0i16; 4]], &mut out), Ok(()));
    assert_eq!(conv::conv2d(&up, &[&[0i16; 16]], &mut out), Err(eomap::Error::Shape));
    let first = conv::Conv {
        input_layout: Layout::ChannelsFirst,
        ..up
    };
    assert_eq!(conv::conv2d(&first, &[&[0i16; 4]], &mut out), Err(eomap::Error::Shape));
    let odd = conv::Conv { size: 3, ..up };
    assert_eq!(
        conv::conv2d(&odd, &[&[0i16; 1]], &mut [0i16; 9]),
        Err(eomap::Error::Shape)
    );
    let big = conv::Conv { size: 65, ..p };
    let mut out = vec![0i16; 65 * 65];
    assert_eq!(
        conv::conv2d(&big, &[&vec![0i16; 65 * 65]], &mut out),
        Err(eomap::Error::Shape)
    );
}

/// Parameters that some input could overflow are refused by the ops
/// themselves, for callers that build them without a blob: a bias with no
/// headroom left for the weights, an addition whose rescaled inputs could
/// overflow their sum.
#[test]
fn ops_refuse_parameters_that_could_overflow() {
    let mut w = [0u8; 18];
    w[..2].copy_from_slice(&127i16.to_le_bytes());
    let r = [0u8; 8];
    let fits = (i32::MAX - 127 * 128).to_le_bytes();
    let past = (i32::MAX - 127 * 128 + 1).to_le_bytes();
    let p = |bias: &'static [u8; 4]| conv::Conv {
        in_channels: 1,
        out_channels: 1,
        size: 4,
        kernel: 3,
        dilation: 1,
        input_layout: Layout::ChannelsLast,
        input_zero_point: 0,
        output_zero_point: 0,
        relu: false,
        activations: ActivationBits::INT8,
        upsampled: [false; 2],
        weights: &w,
        bias,
        requant: &r,
    };
    let (fits, past): (&'static [u8; 4], &'static [u8; 4]) = (Box::leak(Box::new(fits)), Box::leak(Box::new(past)));
    let mut out = [0i16; 16];
    assert_eq!(conv::conv2d(&p(fits), &[&[0i16; 16]], &mut out), Ok(()));
    assert_eq!(
        conv::conv2d(&p(past), &[&[0i16; 16]], &mut out),
        Err(eomap::Error::Overflow)
    );
    // An input outside the width the bound was proven for is refused, not wrapped.
    let mut wide = [0i16; 16];
    wide[5] = 128;
    assert_eq!(
        conv::conv2d(&p(fits), &[&wide], &mut out),
        Err(eomap::Error::ActivationRange)
    );
    wide[5] = -128;
    assert_eq!(conv::conv2d(&p(fits), &[&wide], &mut out), Ok(()));

    let huge = add::Add {
        a_requant: (i32::MAX, 12),
        b_requant: (i32::MAX, 12),
        ..Default::default()
    };
    let x = [0i16; 4];
    let mut o = [0i16; 4];
    assert_eq!(add::add(&huge, &x, &x, &mut o), Err(eomap::Error::Overflow));
    assert_eq!(add::add(&add::Add::default(), &x, &x, &mut o), Ok(()));
}

#[test]
fn pool_and_upsample_fast_equal_reference() {
    let mut rng = SmallRng::seed_from_u64(2);
    for _ in 0..50 {
        let bits = random_bits(&mut rng);
        let channels = rng.random_range(1..9);
        let size = 2 * rng.random_range(1..33);
        let input = activations(&mut rng, channels * size * size, bits);
        let mut fast = vec![0i16; input.len() / 4];
        let mut slow = vec![1i16; input.len() / 4];
        pool::max_pool_2x2(channels, size, &input, &mut fast).unwrap();
        pool::max_pool_2x2_reference(channels, size, &input, &mut slow).unwrap();
        assert_eq!(fast, slow);

        let mut fast = vec![0i16; input.len() * 4];
        let mut slow = vec![1i16; input.len() * 4];
        upsample::upsample_2x(channels, size, &input, &mut fast).unwrap();
        upsample::upsample_2x_reference(channels, size, &input, &mut slow).unwrap();
        assert_eq!(fast, slow);
    }
    assert!(pool::max_pool_2x2(1, 3, &[0; 9], &mut [0; 2]).is_err());
}

#[test]
fn add_fast_equals_reference() {
    let mut rng = SmallRng::seed_from_u64(3);
    for _ in 0..200 {
        let bits = random_bits(&mut rng);
        let (sa, sb, so) = (
            rng.random_range(0.001..0.2),
            rng.random_range(0.001..0.2),
            rng.random_range(0.001..0.4),
        );
        let max = f64::max(sa, sb);
        let p = add::Add {
            a_zero_point: zero_point(&mut rng, bits),
            b_zero_point: zero_point(&mut rng, bits),
            out_zero_point: zero_point(&mut rng, bits),
            a_requant: quantize_multiplier(sa / (2.0 * max)),
            b_requant: quantize_multiplier(sb / (2.0 * max)),
            out_requant: quantize_multiplier(2.0 * max / ((1u64 << add::Add::left_shift(bits)) as f64 * so)),
            activations: bits,
        };
        let a = activations(&mut rng, 300, bits);
        let b = activations(&mut rng, 300, bits);
        // Valid multipliers (at most 1/2) keep every sum below half range:
        // the one-pass addition on doubled inputs (the left-shifted
        // variant below takes the chunked one).
        assert!(p.sums_below_half_range());
        if bits != ActivationBits::INT8 {
            // Inputs outside the width count as its nearest end, on both paths.
            let mut outside = a.clone();
            (outside[0], outside[1]) = (i16::MIN, i16::MAX);
            let (mut fast, mut slow) = (vec![0i16; 300], vec![1i16; 300]);
            add::add(&p, &outside, &b, &mut fast).unwrap();
            add::add_reference(&p, &outside, &b, &mut slow).unwrap();
            assert_eq!(fast, slow, "inputs outside the width");
        }
        let (mut fast, mut slow) = (vec![0i16; 300], vec![1i16; 300]);
        add::add(&p, &a, &b, &mut fast).unwrap();
        add::add_reference(&p, &a, &b, &mut slow).unwrap();
        assert_eq!(fast, slow);
        // Over its first input: the same sums (300 elements: several chunks and a part).
        let mut over = a.clone();
        add::add_over_first(&p, &mut over, &b).unwrap();
        assert_eq!(over, slow, "over the first input");
        // Requantizations with a left shift (no blob has them) take the general path, equally exact.
        let shifted = add::Add {
            a_requant: (p.a_requant.0, 1),
            out_requant: (p.out_requant.0, 2),
            ..p
        };
        if shifted.fits() {
            let (mut fast, mut slow) = (vec![0i16; 300], vec![1i16; 300]);
            add::add(&shifted, &a, &b, &mut fast).unwrap();
            add::add_reference(&shifted, &a, &b, &mut slow).unwrap();
            assert_eq!(fast, slow, "left shifts");
        }
        // And both are the real sum to within one output step.
        for i in 0..300 {
            let real = sa * (a[i] as f64 - p.a_zero_point as f64) + sb * (b[i] as f64 - p.b_zero_point as f64);
            let q = (real / so).round() + p.out_zero_point as f64;
            if ((bits.min() + 1) as f64..=(bits.max() - 1) as f64).contains(&q) {
                assert!((fast[i] as f64 - q).abs() <= 1.0, "{} vs {q}", fast[i]);
            }
        }
    }
}

#[test]
fn softmax_is_within_its_documented_bound() {
    let mut rng = SmallRng::seed_from_u64(4);
    let step = 1.0 / 64.0;
    let table: Vec<u8> = attention::exp_table(step, 1024)
        .iter()
        .flat_map(|e| e.to_le_bytes())
        .collect();
    for case in 0..100 {
        let bits = random_bits(&mut rng);
        let channels = rng.random_range(1..9);
        let positions = [1, 7, 256, 1024, 4096][case % 5];
        // From flat (all logits near equal: the case that overflows TFLite Micro) to peaked.
        let logit_scale = [1e-7, 1e-4, 1e-3, 0.01][rng.random_range(0..4)];
        let p = attention::Softmax {
            channels,
            positions,
            key_zero_point: rng.random_range(-20..20),
            query_zero_point: rng.random_range(-20..20),
            // As the quantizer writes it: above 13 bits the logits come shifted right.
            index_requant: quantize_multiplier(logit_scale * (1u32 << attention::logit_shift(bits)) as f64 / step),
            table: &table,
            activations: bits,
        };
        let key = activations(&mut rng, channels * positions, bits);
        let query = activations(&mut rng, channels * positions, bits);
        let mut logits = vec![0i32; positions];
        let mut weights = vec![0u16; positions];
        attention::softmax(&p, &key, &query, &mut logits, &mut weights).unwrap();
        let exact = attention::softmax_reference_f64(&p, logit_scale, &key, &query);
        for (i, (&w, &e)) in weights.iter().zip(&exact).enumerate() {
            let w = w as f64 / 32768.0;
            assert!(
                (w - e).abs() <= 0.02 * e + 4.0 / 32768.0,
                "case {case} pos {i}: {w} vs {e}"
            );
        }
        let total: f64 = weights.iter().map(|&w| w as f64 / 32768.0).sum();
        assert!((total - 1.0).abs() < 0.01 + positions as f64 / 65536.0, "{total}");
    }
}

/// Above 13 bits each logit is summed in `i64` and shifted right by
/// `logit_shift` with rounding: the weights are those of that integer
/// definition (computed here in `i128`), and more channels than
/// [`attention::MAX_CHANNELS`] are refused.
#[test]
fn softmax_of_wide_activations_follows_its_integer_definition() {
    let mut rng = SmallRng::seed_from_u64(41);
    let step = 1.0 / 64.0;
    let table: Vec<u8> = attention::exp_table(step, 1024)
        .iter()
        .flat_map(|e| e.to_le_bytes())
        .collect();
    for case in 0..40 {
        let bits = [ActivationBits::new(14).unwrap(), ActivationBits::MAX_WIDTH][case % 2];
        let shift = attention::logit_shift(bits);
        let channels = rng.random_range(1..=attention::MAX_CHANNELS);
        let positions = [1, 7, 256][case % 3];
        let logit_scale = [1e-9, 1e-8, 1e-7][rng.random_range(0..3)];
        let p = attention::Softmax {
            channels,
            positions,
            key_zero_point: rng.random_range(bits.min()..=bits.max()),
            query_zero_point: rng.random_range(bits.min()..=bits.max()),
            index_requant: quantize_multiplier(logit_scale * (1u32 << shift) as f64 / step),
            table: &table,
            activations: bits,
        };
        let key = activations(&mut rng, channels * positions, bits);
        let query = activations(&mut rng, channels * positions, bits);
        let (mut logits, mut weights) = (vec![0i32; positions], vec![0u16; positions]);
        attention::softmax(&p, &key, &query, &mut logits, &mut weights).unwrap();
        let logit = |i: usize| -> i128 {
            let sum: i128 = (0..channels)
                .map(|c| {
                    let k = key[i * channels + c] as i128 - p.key_zero_point as i128;
                    let q = query[i * channels + c] as i128 - p.query_zero_point as i128;
                    k * q
                })
                .sum();
            (sum + (1 << (shift - 1))).div_euclid(1 << shift)
        };
        let max = (0..positions).map(logit).max().unwrap();
        let e: Vec<u64> = (0..positions)
            .map(|i| {
                let gap = i32::try_from(max - logit(i)).expect("a gap within i32");
                let index = eomap::quant::reference::multiply_by_quantized_multiplier(
                    gap,
                    p.index_requant.0,
                    p.index_requant.1,
                );
                let at = index.clamp(0, 1023) as usize * 4;
                u32::from_le_bytes(table[at..at + 4].try_into().unwrap()) as u64
            })
            .collect();
        let sum: u64 = e.iter().sum();
        for (i, &w) in weights.iter().enumerate() {
            assert_eq!(w as u64, ((e[i] << 15) + sum / 2) / sum, "case {case} position {i}");
        }
    }
    let too_many = attention::Softmax {
        channels: attention::MAX_CHANNELS + 1,
        positions: 4,
        key_zero_point: 0,
        query_zero_point: 0,
        index_requant: quantize_multiplier(1e-6),
        table: &table,
        activations: ActivationBits::MAX_WIDTH,
    };
    let n = too_many.channels * 4;
    let (mut logits, mut weights) = (vec![0i32; 4], vec![0u16; 4]);
    assert!(attention::softmax(&too_many, &vec![0; n], &vec![0; n], &mut logits, &mut weights).is_err());
}

#[test]
fn gate_fast_equals_reference_and_real_value() {
    let mut rng = SmallRng::seed_from_u64(5);
    for _ in 0..100 {
        let bits = random_bits(&mut rng);
        let (sf, so) = (rng.random_range(0.01..0.1), rng.random_range(0.02..0.2));
        let p = attention::Gate {
            zero_point: rng.random_range(bits.min()..=0),
            out_zero_point: rng.random_range(bits.min()..=0),
            // As the quantizer writes it: the product comes shifted right by `gate_shift`.
            requant: quantize_multiplier(sf / ((32768 >> attention::gate_shift(bits)) as f64 * so)),
            activations: bits,
        };
        let positions = 64;
        let features = activations(&mut rng, 5 * positions, bits);
        let weights: Vec<u16> = (0..positions).map(|_| rng.random_range(0..=32768)).collect();
        let (mut fast, mut slow) = (vec![0i16; features.len()], vec![1i16; features.len()]);
        attention::gate(&p, &features, &weights, &mut fast).unwrap();
        attention::gate_reference(&p, &features, &weights, &mut slow).unwrap();
        assert_eq!(fast, slow);
        for i in 0..features.len() {
            let w = weights[i / 5] as f64 / 32768.0;
            let real = sf * (features[i] as f64 - p.zero_point as f64) * (1.0 + w);
            let q = ((real / so).round() + p.out_zero_point as f64).clamp(bits.min() as f64, bits.max() as f64);
            assert!((fast[i] as f64 - q).abs() <= 1.0);
        }
    }
}

#[test]
fn head_fast_equals_reference() {
    let mut rng = SmallRng::seed_from_u64(6);
    for _ in 0..50 {
        let bits = random_bits(&mut rng);
        let in_channels = rng.random_range(1..12);
        let cells = rng.random_range(1..300);
        let weights: Vec<u8> = (0..in_channels).map(|_| rng.random()).collect();
        let bias = rng.random_range(-5000i32..5000).to_le_bytes();
        let requant = requant_bytes(&mut rng, 1, in_channels);
        // Any length the format allows; entries monotone, as a sigmoid's are.
        let len = head::MIN_TABLE_LEN << rng.random_range(0..=4);
        let mut table: Vec<u8> = (0..len).map(|_| rng.random_range(0..=head::MAX_BITS)).collect();
        table.sort_unstable();
        let p = head::Head {
            in_channels,
            input_zero_point: zero_point(&mut rng, bits),
            activations: bits,
            index_zero_point: rng.random_range(0..len as i32),
            weights: &weights,
            bias: &bias,
            requant: &requant,
            table: &table,
        };
        let input = activations(&mut rng, in_channels * cells, bits);
        let mut fast = vec![U5F3::ZERO; cells];
        let mut slow = vec![U5F3::MAX; cells];
        head::head(&p, &input, &mut fast).unwrap();
        head::head_reference(&p, &input, &mut slow).unwrap();
        assert_eq!(fast, slow);
    }
}

#[test]
fn head_refuses_tables_off_the_format() {
    let weights = [1u8; 8];
    let bias = 0i32.to_le_bytes();
    let requant = [(1i32 << 30).to_le_bytes(), 0i32.to_le_bytes()].concat();
    let input = [0i16; 8];
    let mut out = [U5F3::ZERO; 1];
    let rising: Vec<u8> = (0..1024).map(|i| (i * 240 / 1023) as u8).collect();
    let mut falling = rising.clone();
    falling.swap(10, 900);
    let past_t: Vec<u8> = (0..256).map(|i| i as u8).collect();
    for (table, ok) in [
        (&rising[..], true),
        (&rising[..512], true),
        (&rising[..1000], false), // not a power of two
        (&rising[..128], false),  // shorter than an int8 index
        (&falling[..], false),
        (&past_t[..], false),
    ] {
        let p = head::Head {
            in_channels: 8,
            input_zero_point: 0,
            activations: ActivationBits::INT12,
            index_zero_point: 0,
            weights: &weights,
            bias: &bias,
            requant: &requant,
            table,
        };
        assert_eq!(head::head(&p, &input, &mut out).is_ok(), ok, "{} entries", table.len());
        assert_eq!(head::head_reference(&p, &input, &mut out).is_ok(), ok);
    }
}

/// A probability table of `len` entries of `format`, never decreasing
/// (random steps, as trained bins' sigmoids are), its ends now and then at
/// the format's bounds.
fn probability_table(rng: &mut SmallRng, len: usize, format: cdf_head::TableFormat) -> Vec<u8> {
    let most = format.max_entry();
    let mut entries: Vec<u32> = (0..len)
        .map(|_| match rng.random_range(0..20) {
            0 => 0,
            1 => most,
            _ => rng.random_range(0..=most),
        })
        .collect();
    entries.sort_unstable();
    match format {
        cdf_head::TableFormat::Q16 => entries.iter().flat_map(|&e| (e as u16).to_le_bytes()).collect(),
        cdf_head::TableFormat::Q24Interpolated => entries.iter().flat_map(|e| e.to_le_bytes()).collect(),
    }
}

/// A distributional head over 8 channels at 12 bits, zero points 0: the hand cases' parameters.
fn cdf_head_of<'a>(
    weights: &'a [u8],
    bias: &'a [u8],
    requant: &'a [u8],
    table: &'a [u8],
    tradeoff: i32,
) -> cdf_head::CdfHead<'a> {
    cdf_head::CdfHead {
        in_channels: 8,
        input_zero_point: 0,
        activations: ActivationBits::INT12,
        index_zero_point: 0,
        weights,
        bias,
        requant,
        table,
        table_format: cdf_head::TableFormat::Q16,
        tradeoff,
        tie_margin: cdf_head::TieMargin::NONE,
        prior_offsets: &[],
    }
}

#[test]
fn cdf_head_fast_equals_reference() {
    let mut rng = SmallRng::seed_from_u64(16);
    for round in 0..60 {
        let bits = random_bits(&mut rng);
        // The spec's 8 channels (the unrolled path) half the time.
        let in_channels = if round % 2 == 0 { 8 } else { rng.random_range(1..12) };
        let cells = rng.random_range(1..200);
        let weights: Vec<u8> = (0..cdf_head::BINS * in_channels)
            .map(|_| rng.random_range(-127i8..=127) as u8)
            .collect();
        let bias: Vec<u8> = (0..cdf_head::BINS)
            .flat_map(|_| rng.random_range(-5000i32..5000).to_le_bytes())
            .collect();
        let mut requant = requant_bytes(&mut rng, cdf_head::BINS, in_channels);
        // Now and then one bin shifts left: the head's general requantization path.
        if round % 5 == 4 {
            let (m, s) = quantize_multiplier(rng.random_range(1.5..6.0));
            let bin = rng.random_range(0..cdf_head::BINS);
            requant[8 * bin..8 * bin + 8].copy_from_slice(&[m.to_le_bytes(), s.to_le_bytes()].concat());
        }
        let len = cdf_head::MIN_TABLE_LEN << rng.random_range(0..=6);
        let table_format = match round % 4 {
            0 | 3 => cdf_head::TableFormat::Q24Interpolated,
            _ => cdf_head::TableFormat::Q16,
        };
        let table = probability_table(&mut rng, len, table_format);
        // λ over the whole range, its ends often.
        let tradeoff = match rng.random_range(0..6) {
            0 => 1,
            1 => cdf_head::MAX_TRADEOFF,
            _ => rng.random_range(1..=1 << 20),
        };
        // Prior offsets two rounds in three, now and then at the ends of i32 (they saturate).
        let offsets: Vec<u8> = match round % 3 {
            0 => Vec::new(),
            _ => (0..eomap::geometry::T * cdf_head::BINS)
                .flat_map(|_| {
                    match rng.random_range(0..40) {
                        0 => i32::MAX,
                        1 => i32::MIN,
                        _ => rng.random_range(-20_000i32..20_000),
                    }
                    .to_le_bytes()
                })
                .collect(),
        };
        // The prior plane: every step's value, 0 (no prior) and values no step gives.
        let prior: Vec<i8> = (0..cells)
            .map(|_| match rng.random_range(0..4) {
                0 => 0,
                1 => rng.random(),
                _ => eomap::channel::prior_value(rng.random_range(0..eomap::geometry::T)),
            })
            .collect();
        let p = cdf_head::CdfHead {
            in_channels,
            input_zero_point: zero_point(&mut rng, bits),
            activations: bits,
            index_zero_point: rng.random_range(0..len as i32),
            weights: &weights,
            bias: &bias,
            requant: &requant,
            table: &table,
            table_format,
            tradeoff,
            // No tie margin half the time, else anything to a whole probability.
            tie_margin: {
                let part = |rng: &mut SmallRng| match rng.random_range(0..4) {
                    0 => 0,
                    1 => rng.random_range(0..=cdf_head::MAX_TIE_MARGIN),
                    _ => rng.random_range(0..=1 << 16),
                };
                match round % 2 {
                    0 => cdf_head::TieMargin::NONE,
                    _ => cdf_head::TieMargin {
                        base: part(&mut rng),
                        per_step: part(&mut rng),
                    },
                }
            },
            prior_offsets: &offsets,
        };
        let input = activations(&mut rng, in_channels * cells, bits);
        let mut fast = vec![U5F3::ZERO; cells];
        let mut slow = vec![U5F3::MAX; cells];
        cdf_head::cdf_head(&p, &input, &prior, &mut fast).unwrap();
        cdf_head::cdf_head_reference(&p, &input, &prior, &mut slow).unwrap();
        assert_eq!(fast, slow, "round {round}");
        // The decision on each cell's distribution read out is the same.
        for (cell, pixel) in input.chunks_exact(in_channels).enumerate() {
            let c = cdf_head::cell_distribution(&p, pixel, prior.get(cell)).unwrap();
            let step = cdf_head::decide_from(&c, p.tradeoff, p.tie_margin);
            assert_eq!(step, fast[cell], "round {round}, cell {cell}");
        }
        // A wider margin, either part, never makes a cell later.
        let widen = |part: i32, by: i32| (part + by).min(cdf_head::MAX_TIE_MARGIN);
        let wider = cdf_head::CdfHead {
            tie_margin: cdf_head::TieMargin {
                base: widen(p.tie_margin.base, rng.random_range(0..=1 << 20)),
                per_step: widen(p.tie_margin.per_step, rng.random_range(0..=1 << 16)),
            },
            ..p
        };
        let mut leaner = vec![U5F3::MAX; cells];
        cdf_head::cdf_head(&wider, &input, &prior, &mut leaner).unwrap();
        assert!(leaner.iter().zip(&fast).all(|(w, f)| w <= f), "round {round}");
        // Only some cells: those as the reference, the others 0.
        let decided: Vec<bool> = (0..cells).map(|_| rng.random_bool(0.6)).collect();
        let mut some = vec![U5F3::MAX; cells];
        cdf_head::cdf_head_where(&p, &input, &prior, &mut some, |cell| decided[cell]).unwrap();
        for cell in 0..cells {
            let expected = if decided[cell] { slow[cell] } else { U5F3::ZERO };
            assert_eq!(some[cell], expected, "round {round}, cell {cell}");
        }
    }
}

/// The shipped head's kind (8 channels, an interpolated `Q24` table, every
/// bin on its doubled accumulation, prior offsets, a tie margin), which the
/// host computes eight cells at a time (`cdf_head::runs_in_lanes`): equal
/// to the reference on every cell, with and without offsets and margin, on
/// cell counts that leave a partial group, on some cells only, and with
/// tables and trade-offs at their ends.
#[test]
fn cdf_head_in_lanes_equals_reference() {
    let mut rng = SmallRng::seed_from_u64(38);
    for round in 0..48 {
        let bits = random_bits(&mut rng);
        let cells = match round % 3 {
            0 => rng.random_range(1..8),
            1 => 8 * rng.random_range(1..40),
            _ => rng.random_range(9..400),
        };
        let weights: Vec<u8> = (0..cdf_head::BINS * 8)
            .map(|_| rng.random_range(-127i8..=127) as u8)
            .collect();
        let bias: Vec<u8> = (0..cdf_head::BINS)
            .flat_map(|_| rng.random_range(-50_000i32..50_000).to_le_bytes())
            .collect();
        let requant = requant_bytes(&mut rng, cdf_head::BINS, 8);
        let len = cdf_head::MIN_TABLE_LEN << rng.random_range(0..=6);
        let table = probability_table(&mut rng, len, cdf_head::TableFormat::Q24Interpolated);
        let tradeoff = match rng.random_range(0..6) {
            0 => 1,
            1 => cdf_head::MAX_TRADEOFF,
            _ => rng.random_range(1..=1 << 20),
        };
        let offsets: Vec<u8> = match round % 2 {
            0 => Vec::new(),
            _ => (0..eomap::geometry::T * cdf_head::BINS)
                .flat_map(|_| rng.random_range(-2_000_000i32..2_000_000).to_le_bytes())
                .collect(),
        };
        let prior: Vec<i8> = (0..cells)
            .map(|_| match rng.random_range(0..4) {
                0 => 0,
                1 => rng.random(),
                _ => eomap::channel::prior_value(rng.random_range(0..eomap::geometry::T)),
            })
            .collect();
        let part = |rng: &mut SmallRng| match rng.random_range(0..4) {
            0 => 0,
            1 => rng.random_range(0..=cdf_head::MAX_TIE_MARGIN),
            _ => rng.random_range(0..=1 << 18),
        };
        let tie_margin = match round % 4 {
            0 | 1 => cdf_head::TieMargin::NONE,
            // `δ_s = λ`: a step scores exactly its bound wherever the
            // distribution is flat up to the best step (the lean's tie).
            2 if round % 8 == 2 => cdf_head::TieMargin {
                base: 0,
                per_step: tradeoff,
            },
            _ => cdf_head::TieMargin {
                base: part(&mut rng),
                per_step: part(&mut rng),
            },
        };
        let p = cdf_head::CdfHead {
            in_channels: 8,
            input_zero_point: zero_point(&mut rng, bits),
            activations: bits,
            // Anywhere in the table, its ends too (the fine index clamps at both).
            index_zero_point: match rng.random_range(0..4) {
                0 => 0,
                1 => len as i32 - 1,
                _ => rng.random_range(0..len as i32),
            },
            weights: &weights,
            bias: &bias,
            requant: &requant,
            table: &table,
            table_format: cdf_head::TableFormat::Q24Interpolated,
            tradeoff,
            tie_margin,
            prior_offsets: &offsets,
        };
        assert!(cdf_head::runs_in_lanes(&p), "round {round}");
        let input = activations(&mut rng, 8 * cells, bits);
        let mut fast = vec![U5F3::MAX; cells];
        let mut slow = vec![U5F3::MAX; cells];
        cdf_head::cdf_head(&p, &input, &prior, &mut fast).unwrap();
        cdf_head::cdf_head_reference(&p, &input, &prior, &mut slow).unwrap();
        assert_eq!(fast, slow, "round {round}");
        // Some cells only (whole groups of none among them): the others 0.
        let decided: Vec<bool> = (0..cells).map(|c| c / 8 % 3 != 1 && rng.random_bool(0.7)).collect();
        let mut some = vec![U5F3::MAX; cells];
        cdf_head::cdf_head_where(&p, &input, &prior, &mut some, |cell| decided[cell]).unwrap();
        for cell in 0..cells {
            let expected = if decided[cell] { slow[cell] } else { U5F3::ZERO };
            assert_eq!(some[cell], expected, "round {round}, cell {cell}");
        }
    }
}

/// The hand cases' head: zero weights, requantization by 1 (the bias is
/// the index), the identity table (index i stands for probability
/// i / 4096 · 65536 = 16 i, `Q16`), and biases for no vehicle before step
/// 10, then one with probability 1/2 (index 2048), then 3/4 from step 20.
struct HandCase {
    table: Vec<u8>,
    weights: [u8; cdf_head::BINS * 8],
    requant: Vec<u8>,
    bias: Vec<u8>,
}

impl HandCase {
    fn new() -> Self {
        let index = |j: usize| match j {
            0..=9 => 0i32,
            10..=19 => 2048,
            _ => 3072,
        };
        Self {
            table: (0..4096u32).flat_map(|i| ((i * 16) as u16).to_le_bytes()).collect(),
            weights: [0u8; cdf_head::BINS * 8],
            requant: (0..cdf_head::BINS)
                .flat_map(|_| [(1i32 << 30).to_le_bytes(), 1i32.to_le_bytes()].concat())
                .collect(),
            bias: (0..cdf_head::BINS).flat_map(|j| index(j).to_le_bytes()).collect(),
        }
    }

    /// The one cell's step at `lambda` and `margin`: the fast path's, held
    /// equal to the reference's and to the decision on the cell's
    /// distribution read out (`cell_distribution`, `decide_from`).
    fn decide(&self, lambda: f64, margin: cdf_head::TieMargin) -> u8 {
        let tradeoff = cdf_head::tradeoff_q24(lambda).unwrap();
        let p = cdf_head::CdfHead {
            tie_margin: margin,
            ..cdf_head_of(&self.weights, &self.bias, &self.requant, &self.table, tradeoff)
        };
        let input = [0i16; 8];
        let (mut out, mut reference) = ([U5F3::ZERO; 1], [U5F3::MAX; 1]);
        cdf_head::cdf_head(&p, &input, &[], &mut out).unwrap();
        cdf_head::cdf_head_reference(&p, &input, &[], &mut reference).unwrap();
        assert_eq!(out, reference, "λ {lambda}, {margin:?}");
        let c = cdf_head::cell_distribution(&p, &input, None).unwrap();
        assert_eq!(
            cdf_head::decide_from(&c, tradeoff, margin),
            out[0],
            "λ {lambda}, {margin:?}"
        );
        out[0].to_bits() / 8
    }
}

/// The interpolated table by hand: each bin's requantized accumulator is
/// its bias (zero weights, requantization by 1), read as a fine index `2^8`
/// finer than the table; the entries are `1000 i`, and from entry 128 on a
/// step from 0 to the largest `Q24` value shows the product cannot wrap.
#[test]
fn cdf_head_interpolates_between_entries_at_the_fine_index() {
    let line: Vec<u32> = (0..256).map(|i| 1000 * i).collect();
    let step: Vec<u32> = (0..256).map(|i| if i < 128 { 0 } else { (1 << 24) - 1 }).collect();
    let bytes = |t: &[u32]| -> Vec<u8> { t.iter().flat_map(|e| e.to_le_bytes()).collect() };
    let requant: Vec<u8> = (0..cdf_head::BINS)
        .flat_map(|_| [(1i32 << 30).to_le_bytes(), 1i32.to_le_bytes()].concat())
        .collect();
    let weights = [0u8; cdf_head::BINS * 8];
    /// A table, its index zero point, a rising fine index per bin (the rest
    /// repeat the last) and the expected `c_k`.
    type Case<'a> = (&'a [u32], i32, &'a [i32], &'a [i32]);
    let cases: [Case; 3] = [
        (
            &line,
            0,
            &[-300, 0, 1, 255, 256, 5 * 256 + 128, 255 * 256, 255 * 256 + 7, i32::MAX],
            // (1000 · w + 128) >> 8 past entry i: 1 → 4, 255 → 996, 128 past 5 → 5500; the last entry and past it clamp.
            &[0, 0, 4, 996, 1000, 5500, 255_000, 255_000, 255_000],
        ),
        // The zero point moves the whole fine index by 2^8 · z.
        (&line, 3, &[-3 * 256, -3 * 256 + 64], &[0, 250]),
        // 0 to 2^24 − 1 in one entry at weight 255: (4,278,189,825 + 128) >> 8, inside `u32`.
        (&step, 0, &[127 * 256 + 255, 128 * 256], &[16_711_679, (1 << 24) - 1]),
    ];
    for (table, zero, fine, expected) in cases {
        let table = bytes(table);
        let last = *fine.last().unwrap();
        let bias: Vec<u8> = (0..cdf_head::BINS)
            .flat_map(|j| fine.get(j).copied().unwrap_or(last).to_le_bytes())
            .collect();
        let p = cdf_head::CdfHead {
            index_zero_point: zero,
            table_format: cdf_head::TableFormat::Q24Interpolated,
            ..cdf_head_of(&weights, &bias, &requant, &table, 1)
        };
        let c = cdf_head::cell_distribution(&p, &[0i16; 8], None).unwrap();
        let last = *expected.last().unwrap();
        for (j, &ck) in c.iter().enumerate() {
            assert_eq!(ck, expected.get(j).copied().unwrap_or(last), "zero {zero}, bin {j}");
        }
        // The fast path decides as the distribution says, at every trade-off.
        for tradeoff in [1, 1 << 10, 1 << 16, 1 << 20, cdf_head::MAX_TRADEOFF] {
            let p = cdf_head::CdfHead { tradeoff, ..p };
            let mut out = [U5F3::MAX; 1];
            cdf_head::cdf_head(&p, &[0i16; 8], &[], &mut out).unwrap();
            assert_eq!(
                out[0],
                cdf_head::decide_from(&c, tradeoff, p.tie_margin),
                "λ {tradeoff}"
            );
        }
    }
}

/// Tables the head refuses, of either format: too short, not a power of
/// two, falling, an entry past the format's largest.
#[test]
fn cdf_head_refuses_tables_off_their_format() {
    use cdf_head::TableFormat::{Q24Interpolated, Q16};
    let rising = |n: u32, most: u32| -> Vec<u32> { (0..n).map(|i| i * (most / n)).collect() };
    let q16 = |t: &[u32]| -> Vec<u8> { t.iter().flat_map(|&e| (e as u16).to_le_bytes()).collect() };
    let q24 = |t: &[u32]| -> Vec<u8> { t.iter().flat_map(|e| e.to_le_bytes()).collect() };
    let mut falling = rising(512, 1 << 24);
    falling.swap(3, 400);
    let mut past = rising(512, 1 << 24);
    past[511] = 1 << 24;
    for (table, format, ok) in [
        (q16(&rising(512, 65535)), Q16, true),
        (q24(&rising(512, 1 << 24)), Q24Interpolated, true),
        (q24(&rising(512, 1 << 24)), Q16, false), // 1024 u16 entries, falling every other
        (q24(&rising(128, 1 << 24)), Q24Interpolated, false),
        (q24(&rising(500, 1 << 24)), Q24Interpolated, false),
        (q24(&falling), Q24Interpolated, false),
        (q24(&past), Q24Interpolated, false),
        (q24(&rising(512, 1 << 24))[..2046].to_vec(), Q24Interpolated, false),
    ] {
        assert_eq!(
            cdf_head::valid_table(&table, format),
            ok,
            "{} bytes, {format:?}",
            table.len()
        );
        let weights = [1u8; cdf_head::BINS * 8];
        let bias = [0u8; 4 * cdf_head::BINS];
        let requant: Vec<u8> = (0..cdf_head::BINS)
            .flat_map(|_| [(1i32 << 30).to_le_bytes(), 0i32.to_le_bytes()].concat())
            .collect();
        let p = cdf_head::CdfHead {
            table_format: format,
            ..cdf_head_of(&weights, &bias, &requant, &table, 1 << 16)
        };
        let mut out = [U5F3::ZERO; 1];
        assert_eq!(cdf_head::cdf_head(&p, &[0i16; 8], &[], &mut out).is_ok(), ok);
        assert_eq!(cdf_head::cdf_head_reference(&p, &[0i16; 8], &[], &mut out).is_ok(), ok);
    }
}

/// The decision by hand: every bin's logit is set through its bias alone
/// (zero weights), and the table is the identity on probabilities, so
/// `c_k` is known exactly.
#[test]
fn cdf_head_picks_the_step_of_least_miss_plus_lambda_aggressiveness() {
    let hand = HandCase::new();
    let decide = |lambda: f64| hand.decide(lambda, cdf_head::TieMargin::NONE);
    // c_k = 0 up to k = 10 (bins 0..9), 1/2 up to 20, 3/4 after. The cost of k:
    // λ = 0.01: k = 10 costs 0.21; k = 20 costs 0.5 + 0.11 = 0.61; k = 30: 0.75 + 0.01. So 10.
    assert_eq!(decide(0.01), 10);
    // λ = 0.06: 10 costs 1.26, 20 costs 1.16, 30 costs 0.81: 30 (free for the horizon).
    assert_eq!(decide(0.06), 30);
    // λ = 0.04: 10 costs 0.84, 20: 0.94, 30: 0.79: 30; λ = 0.03: 0.63, 0.83, 0.78: 10.
    assert_eq!(decide(0.04), 30);
    assert_eq!(decide(0.03), 10);
}

/// The tie margin by hand, on the table of the case above: the map is the
/// earliest step whose cost is within `δ` of the lowest, and at `δ = 0`
/// the decision is the one without a margin.
#[test]
fn cdf_head_tie_margin_takes_the_earliest_step_within_it() {
    let hand = HandCase::new();
    let decide_at =
        |delta: f64, per_step: f64| hand.decide(0.04, cdf_head::TieMargin::from_real(delta, per_step).unwrap());
    let decide = |delta: f64| decide_at(delta, 0.0);
    // λ = 0.04: k = 30 costs 0.79 (the lowest), 29 costs 0.83, 20 costs 0.94,
    // 10 costs 0.84, and k < 10 costs 0.04 · (31 − k): 9 costs 0.88, 0 costs 1.24.
    assert_eq!(decide(0.0), 30);
    assert_eq!(decide(0.035), 30, "29 is 0.04 dearer");
    assert_eq!(decide(0.045), 29);
    assert_eq!(decide(0.055), 10, "the near tie leans early");
    assert_eq!(decide(0.1), 9);
    assert_eq!(decide(0.46), 0, "everything within the margin: occupied now");
    // The part per step: 10 is 20 steps before 30, so δ_s = 0.0025 adds 0.05
    // there (and 0.0025 at 29, not enough alone): 10 wins, 9 (0.09 dearer at
    // 21 steps, 0.0525 of margin) does not.
    assert_eq!(decide_at(0.0, 0.0015), 30);
    assert_eq!(decide_at(0.0, 0.0026), 10);
    assert_eq!(decide_at(0.01, 0.0026), 10);
    // Out of range, either part: refused.
    for bad in [-1, cdf_head::MAX_TIE_MARGIN + 1] {
        for tie_margin in [
            cdf_head::TieMargin { base: bad, per_step: 0 },
            cdf_head::TieMargin { base: 0, per_step: bad },
        ] {
            let p = cdf_head::CdfHead {
                tie_margin,
                ..cdf_head_of(&hand.weights, &hand.bias, &hand.requant, &hand.table, 1)
            };
            assert!(cdf_head::cdf_head(&p, &[0i16; 8], &[], &mut [U5F3::ZERO; 1]).is_err());
        }
    }
    assert_eq!(cdf_head::TieMargin::from_real(-0.1, 0.0), None);
    assert_eq!(cdf_head::TieMargin::from_real(0.0, f64::NAN), None);
    let whole = cdf_head::TieMargin::from_real(1.0, 0.5).unwrap();
    assert_eq!((whole.base, whole.per_step), (cdf_head::MAX_TIE_MARGIN, 1 << 23));
}

/// Prior offsets by hand: a head that on its own says "never occupied"
/// (every bin at index 0), and offsets that set bins `k..` to probability 1
/// on a cell the prior reaches at step `k`: the map there is `k`, as
/// physics says, at any trade-off a certain arrival wins; elsewhere it is `T`.
#[test]
fn cdf_head_prior_offsets_move_the_bins_of_the_prior_step() {
    use eomap::channel::prior_value;
    use eomap::geometry::T;
    let table: Vec<u8> = (0..4096u32).flat_map(|i| ((i * 16) as u16).to_le_bytes()).collect();
    let weights = [0u8; cdf_head::BINS * 8];
    let bias = [0u8; 4 * cdf_head::BINS];
    let requant: Vec<u8> = (0..cdf_head::BINS)
        .flat_map(|_| [(1i32 << 30).to_le_bytes(), 1i32.to_le_bytes()].concat())
        .collect();
    // Row k: index 4095 (probability ~1) from bin k on.
    let offsets: Vec<u8> = (0..T)
        .flat_map(|k| (0..cdf_head::BINS).map(move |j| if j >= k { 4095i32 } else { 0 }))
        .flat_map(i32::to_le_bytes)
        .collect();
    let p = cdf_head::CdfHead {
        prior_offsets: &offsets,
        ..cdf_head_of(&weights, &bias, &requant, &table, cdf_head::tradeoff_q24(0.01).unwrap())
    };
    let prior = [0, prior_value(3), prior_value(17), 57];
    let input = [0i16; 8 * 4];
    let (mut fast, mut slow) = ([U5F3::ZERO; 4], [U5F3::MAX; 4]);
    cdf_head::cdf_head(&p, &input, &prior, &mut fast).unwrap();
    cdf_head::cdf_head_reference(&p, &input, &prior, &mut slow).unwrap();
    assert_eq!(fast, slow);
    // 57 is no step's value (the prior never writes it): no offsets there.
    assert_eq!(fast.map(|c| c.to_bits() / 8), [30, 3, 17, 30]);
    // Offsets need a prior value per cell, and exactly T rows of BINS.
    let mut out = [U5F3::ZERO; 4];
    assert!(cdf_head::cdf_head(&p, &input, &prior[..3], &mut out).is_err());
    let short = cdf_head::CdfHead {
        prior_offsets: &offsets[4..],
        ..p
    };
    assert!(cdf_head::cdf_head(&short, &input, &prior, &mut out).is_err());
    assert!(cdf_head::cdf_head_reference(&short, &input, &prior, &mut out).is_err());
    // Without offsets the plane is not read: any length will do.
    let none = cdf_head::CdfHead {
        prior_offsets: &[],
        ..p
    };
    assert!(cdf_head::cdf_head(&none, &input, &[], &mut out).is_ok());
    assert_eq!(out.map(|c| c.to_bits() / 8), [30; 4]);
}

#[test]
fn prior_step_table_equals_the_search() {
    for value in i8::MIN..=i8::MAX {
        assert_eq!(
            eomap::channel::prior_step_fast(value),
            eomap::channel::prior_step(value),
            "{value}"
        );
    }
}

#[test]
fn cdf_head_refuses_parameters_off_the_format() {
    let weights = [1u8; cdf_head::BINS * 8];
    let bias = [0u8; 4 * cdf_head::BINS];
    let requant: Vec<u8> = (0..cdf_head::BINS)
        .flat_map(|_| [(1i32 << 30).to_le_bytes(), 0i32.to_le_bytes()].concat())
        .collect();
    let input = [0i16; 8];
    let mut out = [U5F3::ZERO; 1];
    let rising: Vec<u8> = (0..1024u32).flat_map(|i| ((i * 64) as u16).to_le_bytes()).collect();
    let mut falling = rising.clone();
    falling.swap(20, 1800);
    for (table, tradeoff, ok) in [
        (&rising[..], 1000, true),
        (&rising[..1024], 1000, true),
        (&rising[..1000], 1000, false), // 500 entries: not a power of two
        (&rising[..256], 1000, false),  // 128 entries: too few
        (&rising[..1023], 1000, false), // half an entry
        (&falling[..], 1000, false),
        (&rising[..], 0, false),
        (&rising[..], -5, false),
        (&rising[..], cdf_head::MAX_TRADEOFF + 1, false),
        (&rising[..], cdf_head::MAX_TRADEOFF, true),
    ] {
        let p = cdf_head_of(&weights, &bias, &requant, table, tradeoff);
        let what = format!("{} bytes, λ {tradeoff}", table.len());
        assert_eq!(cdf_head::cdf_head(&p, &input, &[], &mut out).is_ok(), ok, "{what}");
        assert_eq!(
            cdf_head::cdf_head_reference(&p, &input, &[], &mut out).is_ok(),
            ok,
            "{what}"
        );
    }
    // Weights of the wrong count.
    let p = cdf_head_of(&weights[..8], &bias, &requant, &rising, 1000);
    assert!(cdf_head::cdf_head(&p, &input, &[], &mut out).is_err());
    assert_eq!(cdf_head::tradeoff_q24(0.0), None);
    assert_eq!(cdf_head::tradeoff_q24(f64::NAN), None);
    assert_eq!(cdf_head::tradeoff_q24(1.5), None);
    assert_eq!(cdf_head::tradeoff_q24(1.0), Some(cdf_head::MAX_TRADEOFF));
    assert_eq!(cdf_head::tradeoff_q24(0.004), Some(67_109));
}

#[test]
fn floor_fast_equals_reference() {
    use eomap::channel::prior_value;
    use eomap::ops::floor;
    let mut rng = SmallRng::seed_from_u64(41);
    for round in 0..200 {
        let n = rng.random_range(0..300);
        // Prior values: mostly real steps, some 0 (not covered), some no step gives.
        let prior: Vec<i8> = (0..n)
            .map(|_| match rng.random_range(0..4) {
                0 => 0,
                1 => rng.random_range(-128i16..=127) as i8,
                _ => prior_value(rng.random_range(0..=30)),
            })
            .collect();
        let cells: Vec<U5F3> = (0..n + rng.random_range(0..3))
            .map(|_| U5F3::from_bits(rng.random_range(0..=240)))
            .collect();
        let steps = rng.random_range(0..=floor::MAX_STEPS);
        let (mut fast, mut reference) = (cells.clone(), cells.clone());
        floor::floor_by_prior(&mut fast, &prior, steps);
        floor::floor_by_prior_reference(&mut reference, &prior, steps);
        assert_eq!(fast, reference, "round {round}");
        assert!(
            fast.iter().zip(&cells).all(|(f, c)| f <= c),
            "round {round}: only ever earlier"
        );
    }
    // A hand case: prior at step 10, floor 3 steps earlier: 7; a map already earlier stays.
    let mut cells = [U5F3::from_bits(240), U5F3::from_bits(16), U5F3::from_bits(240)];
    floor::floor_by_prior(&mut cells, &[prior_value(10), prior_value(10), 0], 3);
    assert_eq!(cells.map(U5F3::to_bits), [56, 16, 240]);
    // Codes: 0 none, 1 + 31 d + s for s steps and d cells of dilation, nothing past either end.
    use floor::Floor;
    assert_eq!(
        [0, 1, 31, 32, 62, 63, 93, 94].map(floor::floor_of),
        [
            None,
            Some(Floor::plain(0)),
            Some(Floor::plain(30)),
            Some(Floor::dilated(0, 1)),
            Some(Floor::dilated(30, 1)),
            Some(Floor::dilated(0, 2)),
            Some(Floor::dilated(30, 2)),
            None
        ]
    );
    assert_eq!(
        [
            None,
            Some(Floor::plain(30)),
            Some(Floor::plain(31)),
            Some(Floor::dilated(30, 1)),
            Some(Floor::dilated(31, 1)),
            Some(Floor::dilated(0, 3))
        ]
        .map(floor::code_of),
        [Some(0), Some(31), None, Some(62), None, None]
    );
    for code in 0..=u16::MAX {
        let floor = floor::floor_of(code);
        assert_eq!(floor::valid_code(code), code == 0 || floor.is_some(), "code {code}");
        if floor.is_some() {
            assert_eq!(floor::code_of(floor), Some(code), "code {code} round trip");
        }
    }
}

#[test]
fn dilated_floor_fast_equals_reference() {
    use eomap::channel::prior_value;
    use eomap::ops::floor;
    let mut rng = SmallRng::seed_from_u64(43);
    for round in 0..60 {
        // Full planes mostly; short ones now and then (they floor only what they hold).
        let n = match rng.random_range(0..5) {
            0 => rng.random_range(0..CELLS),
            _ => CELLS,
        };
        let covered = rng.random_range(0.0..0.5);
        let prior: Vec<i8> = (0..n)
            .map(|_| match rng.random_bool(covered) {
                true => prior_value(rng.random_range(0..30)),
                false if rng.random_bool(0.05) => rng.random_range(-128i16..=127) as i8,
                false => 0,
            })
            .collect();
        let on_road = rng.random_range(0.3..1.0);
        let drivable: Vec<i8> = (0..rng.random_range(n..=CELLS))
            .map(|_| match rng.random_bool(on_road) {
                true => 127,
                false => rng.random_range(-128i16..=0) as i8,
            })
            .collect();
        let cells: Vec<U5F3> = (0..CELLS + rng.random_range(0..3))
            .map(|_| U5F3::from_bits(rng.random_range(0..=240)))
            .collect();
        let steps = rng.random_range(0..=floor::MAX_STEPS);
        let mut less = cells.clone();
        floor::floor_by_prior(&mut less, &prior, steps);
        for dilation in 1..=floor::MAX_DILATION {
            let (mut fast, mut reference) = (cells.clone(), cells.clone());
            floor::floor_by_dilated_prior(&mut fast, &prior, &drivable, steps, dilation);
            floor::floor_by_dilated_prior_reference(&mut reference, &prior, &drivable, steps, dilation);
            assert_eq!(fast, reference, "round {round}, dilation {dilation}");
            assert!(
                fast.iter().zip(&less).all(|(d, l)| d <= l),
                "round {round}: dilated {dilation} cells, never later than by one cell less"
            );
            less = fast;
        }
    }
    // A hand case: one covered cell at step 10, drivable everywhere but (0, 2).
    let mut prior = vec![0i8; CELLS];
    prior[GRID + 1] = prior_value(10);
    let mut drivable = vec![127i8; CELLS];
    drivable[2] = 0;
    let floored = |drivable: &[i8], dilation: u8| {
        let mut cells = vec![U5F3::from_bits(240); CELLS];
        floor::floor_by_dilated_prior(&mut cells, &prior, drivable, 3, dilation);
        cells
    };
    let cells = floored(&drivable, 1);
    let bits = |cells: &[U5F3], r: usize, c: usize| cells[r * GRID + c].to_bits();
    // Its 3x3 neighbourhood takes step 7; (0, 2) too, being next to it (only the
    // neighbour giving the step must be drivable); one further, nothing.
    assert_eq!(
        [(0, 0), (0, 2), (2, 2), (1, 1)].map(|(r, c)| bits(&cells, r, c)),
        [56; 4]
    );
    assert_eq!([(0, 3), (3, 1)].map(|(r, c)| bits(&cells, r, c)), [240; 2]);
    // Two cells: one further, but not through (0, 2), which is off-road.
    let cells = floored(&drivable, 2);
    assert_eq!([(0, 3), (3, 1), (3, 3)].map(|(r, c)| bits(&cells, r, c)), [56; 3]);
    assert_eq!([(0, 4), (4, 1)].map(|(r, c)| bits(&cells, r, c)), [240; 2]);
    let mut walled = drivable.clone();
    for r in 0..3 {
        walled[r * GRID + 2] = 0;
    }
    assert_eq!(
        bits(&floored(&walled, 2), 0, 3),
        240,
        "(0, 3) is reached only through off-road cells"
    );
    // Off-road, the covered cell spreads nothing, but still caps itself.
    drivable[GRID + 1] = 0;
    let cells = floored(&drivable, 2);
    assert_eq!([bits(&cells, 0, 0), bits(&cells, 1, 1)], [240, 56]);
}
