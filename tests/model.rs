//! Whole-network inference: the planned, fast path against a plain
//! interpreter of the spec written here, from the parameters the blob
//! writer encodes, with its own requantization and integer softmax.

use eomap::arch::{self, LayerKind, ATTENTION_POSITIONS, INPUT, LAYERS, NONE};
use eomap::channel;
use eomap::geometry::{CELLS, HISTORY_LEN, T};
use eomap::model::WORKSPACE_BYTES;
use eomap::ops::floor::Floor;
use eomap::ops::{add, attention, head, ActivationBits};
use eomap::scene::{AgentClass, Lane, Pose, Track};
use eomap::{blob, quant};
use eomap::{
    blob::testing::{random_blob_with, random_layers, random_layers_with_head},
    geometry::Point,
    Eom, Model, Raster, Scene, Weights, Workspace,
};
use fixed::types::U5F3;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

fn scene() -> Scene {
    let mut scene = Scene::new(4.6, 1.9);
    for k in 0..HISTORY_LEN {
        scene
            .ego
            .push(Some(Pose::new(-0.8 * (HISTORY_LEN - 1 - k) as f32, 0.0, 0.0)));
    }
    scene
        .push_lane(Lane::new(&[Point::new(-10.0, -1.75), Point::new(40.0, -1.75)], 3.5).unwrap())
        .unwrap();
    scene
        .push_lane(Lane::new(&[Point::new(40.0, 1.75), Point::new(-10.0, 1.75)], 3.5).unwrap())
        .unwrap();
    let mut car = Track::new(AgentClass::Vehicle, 4.5, 1.9);
    for k in 0..HISTORY_LEN {
        car.push(Some(Pose::new(30.0 - 1.2 * k as f32, 1.75, core::f32::consts::PI)));
    }
    scene.push_agent(car).unwrap();
    scene
}

/// TFLite's `MultiplyByQuantizedMultiplier`, written out here as gemmlowp
/// writes it (a nudged, truncating high multiply, then a rounding right
/// shift, ties away from zero), with the kernel's documented saturation of
/// the left shift: independent of `eomap::quant`.
fn requantize(x: i64, multiplier: i32, shift: i32) -> i64 {
    let x = i32::try_from(x).expect("a parsed blob keeps accumulators in i32") as i64;
    let left = shift.clamp(0, 31) as u32;
    let right = (-shift).clamp(0, 31) as u32;
    let shifted = (x << left).clamp(i32::MIN as i64, i32::MAX as i64);
    let (a, b) = (shifted as i128, multiplier as i128);
    let high = if a == i32::MIN as i128 && b == i32::MIN as i128 {
        i32::MAX as i128
    } else {
        let ab = a * b;
        let nudge = if ab >= 0 { 1i128 << 30 } else { 1 - (1i128 << 30) };
        (ab + nudge) / (1i128 << 31) // truncates toward zero, as C++ does
    };
    if right == 0 {
        return high as i64;
    }
    let mask = (1i128 << right) - 1;
    let remainder = high & mask;
    let threshold = (mask >> 1) + i128::from(high < 0);
    ((high >> right) + i128::from(remainder > threshold)) as i64
}

fn i16_at(bytes: &[u8], i: usize) -> i64 {
    i16::from_le_bytes([bytes[2 * i], bytes[2 * i + 1]]) as i64
}

fn i32_at(bytes: &[u8], i: usize) -> i64 {
    i32::from_le_bytes(bytes[4 * i..4 * i + 4].try_into().unwrap()) as i64
}

/// The network interpreted from the spec and the parameters the writer
/// encodes (not the parsed blob, not the kernel's record-to-op mapping, not
/// its ops): plain loops over every index, `i64` sums, an integer softmax of
/// its own. Activations are `[y][x][c]`, of `bits` bits; the raster is `[c][y][x]`.
fn reference_predict(layers: &[blob::LayerParams], bits: u32, raster: &Raster) -> Eom {
    let (lowest, highest) = (-(1i64 << (bits - 1)), (1i64 << (bits - 1)) - 1);
    let mut outputs: Vec<Vec<i16>> = Vec::new();
    let mut attention_weights: Vec<i64> = Vec::new();
    let mut eom = Eom::free();
    let raster_values = raster.as_slice();
    for (i, (layer, p)) in LAYERS.iter().zip(layers).enumerate() {
        let n = layer.size;
        // Input `slot` at (y, x, c) for a tensor of side `side` and `channels` channels.
        let value = |slot: u8, side: usize, channels: usize, y: usize, x: usize, c: usize| -> i64 {
            match slot {
                INPUT => raster_values[c * side * side + y * side + x] as i64,
                j => outputs[j as usize][(y * side + x) * channels + c] as i64,
            }
        };
        let channels_of = |slot: u8| match slot {
            INPUT => arch::ARCH.input_channels,
            NONE => 0,
            j => LAYERS[j as usize].out_channels,
        };
        // Every layer's tensor written out, the upsamplings' too (the kernel reads
        // those through; this interpreter keeps nothing clever).
        let mut out = match layer.kind {
            LayerKind::Softmax | LayerKind::Head => Vec::new(),
            _ => vec![0i16; layer.out_channels * n * n],
        };
        match layer.kind {
            LayerKind::Conv => {
                let (k, d) = (layer.kernel, layer.dilation);
                let pad = (k / 2 * d) as i64;
                let parts = [layer.inputs[0], layer.inputs[1]];
                let low = if layer.relu { p.output_zero_point as i64 } else { lowest };
                for y in 0..n {
                    for x in 0..n {
                        for co in 0..layer.out_channels {
                            let mut acc = i32_at(&p.sections[1], co);
                            for ky in 0..k {
                                for kx in 0..k {
                                    let (yy, xx) = (y as i64 + (ky * d) as i64 - pad, x as i64 + (kx * d) as i64 - pad);
                                    if yy < 0 || xx < 0 || yy >= n as i64 || xx >= n as i64 {
                                        continue; // padding is the zero point: (z − z) · w = 0
                                    }
                                    let mut ci = 0;
                                    for &slot in parts.iter().filter(|&&s| s != NONE) {
                                        let channels = channels_of(slot);
                                        for c in 0..channels {
                                            let v = value(slot, n, channels, yy as usize, xx as usize, c);
                                            let w = i16_at(
                                                &p.sections[0],
                                                ((co * k + ky) * k + kx) * layer.in_channels + ci,
                                            );
                                            acc += w * (v - p.input_zero_point as i64);
                                            ci += 1;
                                        }
                                    }
                                }
                            }
                            let (m, s) = (i32_at(&p.sections[2], 2 * co), i32_at(&p.sections[2], 2 * co + 1));
                            let q = requantize(acc, m as i32, s as i32) + p.output_zero_point as i64;
                            out[(y * n + x) * layer.out_channels + co] = q.clamp(low, highest) as i16;
                        }
                    }
                }
            }
            LayerKind::MaxPool => {
                let c_n = layer.in_channels;
                for y in 0..n {
                    for x in 0..n {
                        for c in 0..c_n {
                            let taps = [(0, 0), (0, 1), (1, 0), (1, 1)];
                            let max = taps
                                .iter()
                                .map(|&(dy, dx)| value(layer.inputs[0], 2 * n, c_n, 2 * y + dy, 2 * x + dx, c))
                                .max()
                                .unwrap();
                            out[(y * n + x) * c_n + c] = max as i16;
                        }
                    }
                }
            }
            LayerKind::Upsample => {
                let c_n = layer.in_channels;
                for y in 0..n {
                    for x in 0..n {
                        for c in 0..c_n {
                            out[(y * n + x) * c_n + c] = value(layer.inputs[0], n / 2, c_n, y / 2, x / 2, c) as i16;
                        }
                    }
                }
            }
            LayerKind::Add => {
                let c_n = layer.out_channels;
                for y in 0..n {
                    for x in 0..n {
                        for c in 0..c_n {
                            let scaled = |slot: u8, zp: i32, (m, s): (i32, i32)| {
                                // TFLite's 20 bits of headroom at int8, one fewer per extra bit.
                                requantize((value(slot, n, c_n, y, x, c) - zp as i64) << (28 - bits), m, s)
                            };
                            let a = scaled(layer.inputs[0], p.input_zero_point, p.requant[0]);
                            let b = scaled(layer.inputs[1], p.second_zero_point, p.requant[1]);
                            let (m, s) = p.requant[2];
                            let q = requantize(a + b, m, s) + p.output_zero_point as i64;
                            out[(y * n + x) * c_n + c] = q.clamp(lowest, highest) as i16;
                        }
                    }
                }
            }
            LayerKind::Softmax => {
                // Logits l = Σ (K − z_K)(Q − z_Q); e = table[round(gap · scale)]; W = round(2^15 · e / Σ e).
                let c_n = layer.in_channels;
                let positions = n * n;
                let logits: Vec<i64> = (0..positions)
                    .map(|pos| {
                        (0..c_n)
                            .map(|c| {
                                let k = value(layer.inputs[0], n, c_n, pos / n, pos % n, c) - p.input_zero_point as i64;
                                let q =
                                    value(layer.inputs[1], n, c_n, pos / n, pos % n, c) - p.second_zero_point as i64;
                                k * q
                            })
                            .sum()
                    })
                    .collect();
                let max = *logits.iter().max().unwrap();
                let table: Vec<i64> = (0..p.sections[0].len() / 4)
                    .map(|e| i32_at(&p.sections[0], e) as u32 as i64)
                    .collect();
                let (m, s) = p.requant[0];
                let exps: Vec<i64> = logits
                    .iter()
                    .map(|&l| table[requantize(max - l, m, s).clamp(0, table.len() as i64 - 1) as usize])
                    .collect();
                let sum: i64 = exps.iter().sum();
                attention_weights = exps.iter().map(|&e| ((e << 15) + sum / 2) / sum).collect();
            }
            LayerKind::Gate => {
                let c_n = layer.out_channels;
                let (m, s) = p.requant[0];
                for pos in 0..n * n {
                    for c in 0..c_n {
                        let f = value(layer.inputs[0], n, c_n, pos / n, pos % n, c) - p.input_zero_point as i64;
                        let q = requantize(f * ((1 << 15) + attention_weights[pos]), m, s) + p.output_zero_point as i64;
                        out[pos * c_n + c] = q.clamp(lowest, highest) as i16;
                    }
                }
            }
            // The distributional head (a bias per bin): every bin's probability, then
            // the earliest step k whose `c_k + λ (T + 1 − k)` is within the tie margin
            // δ + δ_s (b − k) of the least (step b's), in floats (exact for these integers).
            // Prior offsets (after the biases) add row k to a cell the prior reaches at step k.
            LayerKind::Head if p.sections[1].len() >= 4 * arch::CDF_BINS => {
                let (biases, prior_offsets) = p.biases_and_prior_offsets();
                let offsets = !prior_offsets.is_empty();
                let c_n = layer.in_channels;
                let lambda = p.tradeoff() as f64 / (1u64 << 24) as f64;
                let (delta, per_step) = (
                    p.tie_margin().base as f64 / (1u64 << 24) as f64,
                    p.tie_margin().per_step as f64 / (1u64 << 24) as f64,
                );
                let entries = p.sections[3].len() / 2;
                for (pos, cell) in eom.cells_mut().iter_mut().enumerate() {
                    let mut c = vec![0.0f64];
                    let prior_value = raster_values[channel::PRIOR * CELLS + pos];
                    let step = (0..T).find(|&k| offsets && channel::prior_value(k) == prior_value);
                    for bin in 0..arch::CDF_BINS {
                        let mut acc = i32_at(biases, bin);
                        for ch in 0..c_n {
                            let v = value(layer.inputs[0], n, c_n, pos / n, pos % n, ch);
                            acc += (p.sections[0][bin * c_n + ch] as i8 as i64) * (v - p.input_zero_point as i64);
                        }
                        if let Some(k) = step {
                            acc += i32_at(prior_offsets, arch::CDF_BINS * k + bin);
                        }
                        let acc = acc.clamp(i32::MIN as i64, i32::MAX as i64);
                        let (m, s) = (
                            i32_at(&p.sections[2], 2 * bin) as i32,
                            i32_at(&p.sections[2], 2 * bin + 1) as i32,
                        );
                        let index = (requantize(acc, m, s) + p.output_zero_point as i64).clamp(0, entries as i64 - 1);
                        let at = 2 * index as usize;
                        let q = u16::from_le_bytes([p.sections[3][at], p.sections[3][at + 1]]) as f64 / 65536.0;
                        c.push(q.max(c[bin]));
                    }
                    let cost = |k: usize| c[k] + lambda * (arch::CDF_BINS + 1 - k) as f64;
                    let lowest = (0..=arch::CDF_BINS).fold(0, |b, k| if cost(k) < cost(b) { k } else { b });
                    let margin = |k: usize| delta + per_step * (lowest - k) as f64;
                    let best = (0..=lowest)
                        .find(|&k| cost(k) <= cost(lowest) + margin(k))
                        .unwrap_or(lowest);
                    *cell = U5F3::from_bits(best as u8 * 8);
                }
            }
            LayerKind::Head => {
                let c_n = layer.in_channels;
                let (m, s) = (i32_at(&p.sections[2], 0) as i32, i32_at(&p.sections[2], 1) as i32);
                for (pos, cell) in eom.cells_mut().iter_mut().enumerate() {
                    let mut acc = i32_at(&p.sections[1], 0);
                    for c in 0..c_n {
                        let v = value(layer.inputs[0], n, c_n, pos / n, pos % n, c);
                        acc += (p.sections[0][c] as i8 as i64) * (v - p.input_zero_point as i64);
                    }
                    // The accumulator goes straight to a table index (format version 3).
                    let last = p.sections[3].len() as i64 - 1;
                    let index = (requantize(acc, m, s) + p.output_zero_point as i64).clamp(0, last);
                    *cell = U5F3::from_bits(p.sections[3][index as usize]);
                }
            }
        }
        assert_eq!(outputs.len(), i);
        outputs.push(out);
    }
    // Known-occupied cells (off the drivable area, or under a seen agent's present box) are 0.
    let plane = |c: usize| &raster_values[c * CELLS..(c + 1) * CELLS];
    let (drivable, prior) = (plane(channel::DRIVABLE), plane(channel::PRIOR));
    for (i, cell) in eom.cells_mut().iter_mut().enumerate() {
        if drivable[i] <= 0 || prior[i] == 127 {
            *cell = U5F3::from_bits(0);
        }
    }
    // The physics floor (distributional head, code 1 + s): never later than
    // the prior's step moved s earlier, the step read back by search; from
    // code 2 + T the floor dilated by (code - 1) / (1 + T) cells, read cell
    // by cell by the floor's reference.
    let head = &layers[arch::HEAD_LAYER];
    let per_dilation = 1 + T as u16;
    if head.floor > per_dilation && head.sections[1].len() >= 4 * arch::CDF_BINS {
        let (s, d) = ((head.floor - 1) % per_dilation, (head.floor - 1) / per_dilation);
        eomap::ops::floor::floor_by_dilated_prior_reference(eom.cells_mut(), prior, drivable, s as u8, d as u8);
    } else if head.floor > 0 && head.sections[1].len() >= 4 * arch::CDF_BINS {
        let s = head.floor as i64 - 1;
        for (i, cell) in eom.cells_mut().iter_mut().enumerate() {
            if let Some(k) = (0..T).find(|&k| channel::prior_value(k) == prior[i]) {
                let cap = ((k as i64 - s).max(0) * 8) as u8;
                *cell = U5F3::from_bits(cell.to_bits().min(cap));
            }
        }
    }
    eom
}

/// Prior offsets: inference equals the reference interpreter, and the
/// offsets do move the map (cells the prior reaches, and only those).
#[test]
fn prior_offsets_equal_the_reference_interpreter() {
    let mut raster = Raster::new();
    raster.draw(&scene()).unwrap();
    let mut ws = Box::new(Workspace::new());
    let bits = ActivationBits::INT12;
    let plain = random_layers_with_head(4, bits, arch::HeadKind::Distribution);
    let mut rng = SmallRng::seed_from_u64(77);
    let mut layers = plain.clone();
    // Offsets of the size of a few logits in accumulator units: large enough to move decisions.
    let offsets: Vec<u8> = (0..eomap::ops::cdf_head::PRIOR_OFFSETS_BYTES / 4)
        .flat_map(|_| rng.random_range(-400_000i32..400_000).to_le_bytes())
        .collect();
    layers[arch::HEAD_LAYER].set_prior_offsets(&offsets);
    let bytes = blob::encode(&layers, bits);
    assert_eq!(bytes[4..6], blob::PRIOR_OFFSETS_VERSION.to_le_bytes());
    let weights = Weights::parse(&bytes).unwrap();
    assert!(weights.prior_offsets());
    let mut eom = Eom::free();
    Model::new(weights).predict(&raster, &mut ws, &mut eom).unwrap();
    assert_eq!(eom, reference_predict(&layers, bits.bits(), &raster));
    let mut without = Eom::free();
    Model::new(Weights::parse(&blob::encode(&plain, bits)).unwrap())
        .predict(&raster, &mut ws, &mut without)
        .unwrap();
    let prior = raster.plane(channel::PRIOR);
    let moved: Vec<usize> = (0..CELLS).filter(|&i| eom.cells()[i] != without.cells()[i]).collect();
    assert!(!moved.is_empty(), "the offsets moved no cell");
    assert!(moved.iter().all(|&i| channel::prior_step(prior[i]).is_some()));
}

/// The reference's requantization against TFLite's rounding on hand cases.
#[test]
fn the_references_requantization_rounds_as_tflite_does() {
    let half = 1 << 30; // multiplier 0.5
    assert_eq!(requantize(3, half, 0), 2); // 1.5 rounds up
    assert_eq!(requantize(-3, half, 0), -1); // -1.5 rounds up (nudged high multiply)
    assert_eq!(requantize(6, half, -2), 1); // 3 / 4 = 0.75 → 1
    assert_eq!(requantize(-10, half, -2), -1); // -5 / 4 = -1.25 → -1
    assert_eq!(requantize(-12, half, -3), -1); // -6 / 8 = -0.75 → -1
    assert_eq!(requantize(-4, half, -2), -1); // -2 / 4 = -0.5 → -1, ties away from zero
    assert_eq!(requantize(5, half, 2), 10); // 5 · 4 · 0.5
}

#[test]
fn planned_inference_equals_the_reference_interpreter() {
    let mut raster = Raster::new();
    raster.draw(&scene()).unwrap();
    let mut ws = Box::new(Workspace::new());
    for (seed, bits) in [
        (0, ActivationBits::INT12),
        (1, ActivationBits::INT12),
        (2, ActivationBits::INT8),
    ] {
        let layers = random_layers(seed, bits);
        let bytes = blob::encode(&layers, bits);
        let weights = Weights::parse(&bytes).unwrap();
        let model = Model::new(weights);
        let mut eom = Eom::free();
        model.predict(&raster, &mut ws, &mut eom).unwrap();
        let expected = reference_predict(&layers, bits.bits(), &raster);
        assert_eq!(eom, expected, "seed {seed}, {} bits", bits.bits());
        // Not a constant map: the random network reacts to its input.
        let distinct: std::collections::BTreeSet<U5F3> = eom.cells().iter().copied().collect();
        assert!(distinct.len() > 3, "seed {seed}: {distinct:?}");
        // Deterministic, whatever the workspace held before.
        let mut again = Eom::free();
        model.predict(&raster, &mut ws, &mut again).unwrap();
        assert_eq!(again, eom);
    }
}

/// The map `weights` give as they are.
fn plain_map(weights: &Weights<'_>, raster: &Raster, ws: &mut Workspace) -> Eom {
    let mut eom = Eom::free();
    Model::new(*weights).predict(raster, ws, &mut eom).unwrap();
    eom
}

#[test]
fn a_distributional_head_equals_the_reference_interpreter_at_every_tradeoff() {
    let mut raster = Raster::new();
    raster.draw(&scene()).unwrap();
    let mut ws = Box::new(Workspace::new());
    let bits = ActivationBits::INT12;
    let mut layers = random_layers_with_head(4, bits, arch::HeadKind::Distribution);
    let bytes = blob::encode(&layers, bits);
    assert_eq!(bytes[4..6], blob::DISTRIBUTION_VERSION.to_le_bytes());
    let weights = Weights::parse(&bytes).unwrap();
    assert_eq!(weights.head(), arch::HeadKind::Distribution);
    // Larger λ, later maps: no cell's step ever moves earlier.
    let mut last: Option<Eom> = None;
    for lambda in [0.0005, 0.004, 0.03, 0.2] {
        let q = eomap::ops::cdf_head::tradeoff_q24(lambda).unwrap();
        let model = Model::new(weights.with_tradeoff(q).unwrap());
        let mut eom = Eom::free();
        model.predict(&raster, &mut ws, &mut eom).unwrap();
        layers[arch::HEAD_LAYER].set_tradeoff(q);
        let expected = reference_predict(&layers, bits.bits(), &raster);
        assert_eq!(eom, expected, "λ {lambda}");
        // The same map from the blob's own trade-off, the head alone run again.
        let own = Model::new(weights);
        own.predict(&raster, &mut ws, &mut Eom::free()).unwrap();
        let mut again = Eom::free();
        own.map_at_tradeoff(&raster, &ws, q, &mut again).unwrap();
        assert_eq!(again, expected, "λ {lambda}, the head alone");
        if let Some(previous) = &last {
            assert!(eom
                .cells()
                .iter()
                .zip(previous.cells())
                .all(|(now, before)| now >= before));
        }
        let distinct: std::collections::BTreeSet<U5F3> = eom.cells().iter().copied().collect();
        assert!(distinct.len() > 1, "λ {lambda}: {distinct:?}");
        last = Some(eom);
    }
    // The tie margin: the reference's at every δ, never later than without,
    // from the blob's own margin and from the head alone run again.
    let own_tradeoff = weights.tradeoff().unwrap();
    layers[arch::HEAD_LAYER].set_tradeoff(own_tradeoff);
    let mut last: Option<Eom> = None;
    for (delta, per_step) in [(0.0, 0.0), (0.002, 0.0), (0.002, 1e-4), (0.02, 1e-3), (0.2, 0.01)] {
        let q = eomap::ops::cdf_head::TieMargin::from_real(delta, per_step).unwrap();
        let model = Model::new(weights.with_tie_margin(q).unwrap());
        let mut eom = Eom::free();
        model.predict(&raster, &mut ws, &mut eom).unwrap();
        layers[arch::HEAD_LAYER].set_tie_margin(q);
        assert_eq!(eom, reference_predict(&layers, bits.bits(), &raster), "δ {delta}");
        let encoded = blob::encode(&layers, bits);
        assert_eq!(Weights::parse(&encoded).unwrap().tie_margin(), Some(q));
        let mut again = Eom::free();
        let at = eomap::Decision {
            tradeoff: own_tradeoff,
            tie_margin: q,
        };
        Model::new(weights)
            .map_at_decision(&raster, &ws, at, &mut again)
            .unwrap();
        assert_eq!(again, eom, "δ {delta}, the head alone");
        if let Some(previous) = &last {
            assert!(eom
                .cells()
                .iter()
                .zip(previous.cells())
                .all(|(now, before)| now <= before));
        }
        last = Some(eom);
    }
    assert_ne!(
        last,
        Some(plain_map(&weights, &raster, &mut ws)),
        "no margin moved a cell"
    );
    layers[arch::HEAD_LAYER].set_tie_margin(eomap::ops::cdf_head::TieMargin::NONE);
    // The physics floor: the reference's, at the blob's own trade-off, never
    // later than the prior where it covers a cell, and none is the plain map.
    assert_eq!(weights.floor(), None);
    let plain = {
        let mut eom = Eom::free();
        Model::new(weights).predict(&raster, &mut ws, &mut eom).unwrap();
        eom
    };
    let prior = raster.plane(channel::PRIOR);
    let covered = prior.iter().filter(|&&v| channel::prior_step(v).is_some()).count();
    assert!(covered > 20, "{covered} cells under the prior");
    let mut changed = false;
    let floors = [0u8, 2, 30]
        .map(Floor::plain)
        .into_iter()
        .chain([(0u8, 1), (1, 1), (30, 1), (0, 2), (2, 2)].map(|(s, d)| Floor::dilated(s, d)));
    let mut dilated_changed = false;
    for at in floors {
        let steps = at.steps;
        let floored = weights.with_floor(Some(at)).unwrap();
        assert_eq!(floored.floor(), Some(at));
        let model = Model::new(floored);
        let mut eom = Eom::free();
        model.predict(&raster, &mut ws, &mut eom).unwrap();
        layers[arch::HEAD_LAYER].floor = eomap::ops::floor::code_of(Some(at)).unwrap();
        assert_eq!(eom, reference_predict(&layers, bits.bits(), &raster), "floor {steps}");
        let mut again = Eom::free();
        model.map_at_tradeoff(&raster, &ws, own_tradeoff, &mut again).unwrap();
        assert_eq!(again, eom, "floor {steps}, the head alone");
        for ((now, before), &v) in eom.cells().iter().zip(plain.cells()).zip(prior) {
            assert!(now <= before);
            if let Some(k) = channel::prior_step(v) {
                assert!(now.to_bits() as usize <= 8 * k.saturating_sub(steps as usize));
            }
        }
        changed |= eom != plain;
        if at.dilation > 0 {
            // Dilated, never later than by one cell less at the same steps.
            let one_less = Floor::dilated(steps, at.dilation - 1);
            let plain_floor = Model::new(weights.with_floor(Some(one_less)).unwrap());
            let mut undilated = Eom::free();
            plain_floor.predict(&raster, &mut ws, &mut undilated).unwrap();
            assert!(eom.cells().iter().zip(undilated.cells()).all(|(d, u)| d <= u));
            dilated_changed |= eom != undilated;
        }
        // Encoded with its floor, the blob parses to the same weights.
        let bytes = blob::encode(&layers, bits);
        assert_eq!(Weights::parse(&bytes).unwrap().floor(), Some(at));
    }
    assert!(changed, "no floor changed the map");
    assert!(dilated_changed, "the dilation changed no cell");
    assert_eq!(
        weights
            .with_floor(Some(Floor::plain(2)))
            .unwrap()
            .with_floor(None)
            .unwrap()
            .floor(),
        None
    );
    layers[arch::HEAD_LAYER].floor = 0;
    assert_eq!(
        weights.with_floor(Some(Floor::plain(31))).unwrap_err(),
        eomap::Error::BadTradeoff {
            layer: arch::HEAD_LAYER as u8
        }
    );
    // A trade-off out of range, and one asked of a map head, are refused.
    assert_eq!(
        weights.with_tradeoff(0).unwrap_err(),
        eomap::Error::BadTradeoff {
            layer: arch::HEAD_LAYER as u8
        }
    );
    let map = random_blob_with(4, bits);
    let map = Weights::parse(&map).unwrap();
    assert_eq!(map.head(), arch::HeadKind::Map);
    assert_eq!(map.tradeoff(), None);
    assert!(map.with_tradeoff(1000).is_err());
    assert!(map.with_floor(Some(Floor::plain(0))).is_err() && map.floor().is_none());
    let map = Model::new(map);
    map.predict(&raster, &mut ws, &mut Eom::free()).unwrap();
    assert!(matches!(
        map.map_at_tradeoff(&raster, &ws, 1000, &mut Eom::free()),
        Err(eomap::Error::BadTradeoff { .. })
    ));
    assert!(matches!(
        Model::new(weights).map_at_tradeoff(&raster, &ws, 0, &mut Eom::free()),
        Err(eomap::Error::BadTradeoff { .. })
    ));
}

#[test]
fn workspace_is_within_a_tenth_of_the_least_possible() {
    let scratch = ATTENTION_POSITIONS * (4 + 2);
    let least = 2 * arch::PEAK_LIVE_VALUES + scratch;
    assert!(WORKSPACE_BYTES * 10 <= least * 11, "{WORKSPACE_BYTES} vs {least}");
}

/// A blob of `bits`-bit activations with every value drawn up to the limits
/// `Weights::parse` enforces: weights at ±127, zero points anywhere in the
/// width, biases that leave just the headroom the worst-case input needs,
/// multipliers and shifts across TFLite's whole range, random tables.
fn extreme_layers(rng: &mut SmallRng, bits: ActivationBits) -> Vec<blob::LayerParams> {
    let base_bytes = random_blob_with(rng.random(), bits);
    let base = Weights::parse(&base_bytes).unwrap();
    let mut layers: Vec<blob::LayerParams> = base.layers().iter().map(blob::LayerParams::from_record).collect();
    let zp_out = output_zero_points(rng, bits);
    let magnitude = bits.magnitude() as i64;
    let zp_of = |input: u8, zp_out: &[i32; arch::LAYER_COUNT]| match input {
        INPUT => blob::RASTER_ZERO_POINT,
        NONE => 0,
        j => zp_out[j as usize],
    };
    let multiplier = |rng: &mut SmallRng| -> (i32, i32) {
        let m = match rng.random_range(0..8) {
            0 => 0,
            1 => 1 << 30,
            2 => i32::MAX,
            _ => rng.random_range(1 << 30..=i32::MAX),
        };
        // Mostly the shifts a network needs, sometimes the extremes.
        let shift = match rng.random_range(0..6) {
            0 => rng.random_range(quant::MIN_SHIFT..=quant::MAX_SHIFT),
            _ => rng.random_range(-24..=2),
        };
        (m, shift)
    };
    for (i, l) in LAYERS.iter().enumerate() {
        let p = &mut layers[i];
        p.input_zero_point = zp_of(l.inputs[0], &zp_out);
        p.second_zero_point = if l.inputs[1] == NONE {
            p.input_zero_point
        } else {
            zp_of(l.inputs[1], &zp_out)
        };
        p.output_zero_point = zp_out[i];
        match l.kind {
            LayerKind::Conv | LayerKind::Head => {
                let wide = l.kind == LayerKind::Conv;
                let depth = l.in_channels * l.kernel * l.kernel;
                let mut bias = Vec::new();
                let mut weights = Vec::new();
                let mut requant = Vec::new();
                for _ in 0..l.out_channels {
                    let row: Vec<i16> = (0..depth)
                        .map(|_| match rng.random_range(0..4) {
                            0 => 127,
                            1 => -127,
                            _ => rng.random_range(-127..=127),
                        })
                        .collect();
                    let abs_sum: i64 = row.iter().map(|&w| (w as i64).abs()).sum();
                    let headroom = i32::MAX as i64 - abs_sum * (magnitude + (p.input_zero_point as i64).abs());
                    let b = match rng.random_range(0..4) {
                        0 => headroom,
                        1 => -headroom,
                        _ => rng.random_range(-headroom..=headroom),
                    };
                    bias.extend_from_slice(&(b as i32).to_le_bytes());
                    for w in row {
                        if wide {
                            weights.extend_from_slice(&w.to_le_bytes());
                        } else {
                            weights.push(w as i8 as u8);
                        }
                    }
                    let (m, s) = multiplier(rng);
                    requant.extend_from_slice(&m.to_le_bytes());
                    requant.extend_from_slice(&s.to_le_bytes());
                }
                p.sections[0] = weights;
                p.sections[1] = bias;
                p.sections[2] = requant;
                if l.kind == LayerKind::Head {
                    // Any table length the format allows, any monotone entries, any index of logit 0.
                    let len = 256usize << rng.random_range(0..=4);
                    let mut table: Vec<u8> = (0..len).map(|_| rng.random_range(0..=head::MAX_BITS)).collect();
                    table.sort_unstable();
                    p.sections[3] = table;
                    p.output_zero_point = rng.random_range(0..len as i32);
                }
            }
            LayerKind::MaxPool | LayerKind::Upsample => {}
            LayerKind::Add => loop {
                p.requant = [multiplier(rng), multiplier(rng), multiplier(rng)];
                let candidate = add::Add {
                    a_zero_point: p.input_zero_point,
                    b_zero_point: p.second_zero_point,
                    out_zero_point: p.output_zero_point,
                    a_requant: p.requant[0],
                    b_requant: p.requant[1],
                    out_requant: p.requant[2],
                    activations: bits,
                };
                if candidate.fits() {
                    break;
                }
            },
            LayerKind::Softmax => {
                p.requant[0] = multiplier(rng);
                let entries = rng.random_range(1..=attention::MAX_TABLE_LEN);
                let mut table = vec![attention::TABLE_ONE];
                table.extend((1..entries).map(|_| rng.random_range(0..=attention::TABLE_ONE)));
                p.sections[0] = table.iter().flat_map(|e| e.to_le_bytes()).collect();
            }
            LayerKind::Gate => p.requant[0] = multiplier(rng),
        }
    }
    layers
}

/// Random output zero points that obey the format's ties: a max-pool or an
/// upsample keeps its input's, the two inputs of a concatenation share one,
/// the raster's is fixed. Tied layers form groups (union-find); each group
/// draws one zero point.
fn output_zero_points(rng: &mut SmallRng, bits: ActivationBits) -> [i32; arch::LAYER_COUNT] {
    let raster = arch::LAYER_COUNT;
    let mut parent: Vec<usize> = (0..=raster).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            i = parent[i];
        }
        i
    }
    let node = |input: u8| if input == INPUT { raster } else { input as usize };
    for (i, l) in LAYERS.iter().enumerate() {
        let tie = |parent: &mut Vec<usize>, a: usize, b: usize| {
            let (ra, rb) = (root(parent, a), root(parent, b));
            parent[ra] = rb;
        };
        match l.kind {
            LayerKind::MaxPool | LayerKind::Upsample => tie(&mut parent, i, node(l.inputs[0])),
            LayerKind::Conv if l.inputs[1] != NONE => tie(&mut parent, node(l.inputs[0]), node(l.inputs[1])),
            _ => {}
        }
    }
    let drawn: Vec<i32> = (0..=raster)
        .map(|_| rng.random_range(bits.min()..=bits.max()))
        .collect();
    let raster_root = root(&mut parent, raster);
    core::array::from_fn(|i| {
        let r = root(&mut parent, i);
        if r == raster_root {
            blob::RASTER_ZERO_POINT
        } else {
            drawn[r]
        }
    })
}

/// Every blob that parses computes exactly: on blobs drawn up to the
/// parser's limits and full-scale random inputs, the planned fast path
/// equals the `i64` reference interpreter bit for bit. `scripts/test.sh`
/// also runs this with overflow checks on (`--profile checked`), so an
/// intermediate that left `i32` would panic rather than pass.
#[test]
fn every_blob_that_parses_computes_exactly() {
    let mut rng = SmallRng::seed_from_u64(16);
    let mut ws = Box::new(Workspace::new());
    let mut distinct_maps = std::collections::BTreeSet::new();
    for case in 0..12 {
        let bits = if case % 3 == 2 {
            ActivationBits::INT8
        } else {
            ActivationBits::INT12
        };
        let layers = extreme_layers(&mut rng, bits);
        let bytes = blob::encode(&layers, bits);
        let weights = Weights::parse(&bytes).unwrap_or_else(|e| panic!("case {case}: {e}"));
        let values: Vec<i8> = (0..arch::RASTER_VALUES)
            .map(|_| match rng.random_range(0..4) {
                0 => -128,
                1 => 127,
                _ => rng.random(),
            })
            .collect();
        let raster = Raster::from_slice(&values).unwrap();
        let mut eom = Eom::free();
        Model::new(weights).predict(&raster, &mut ws, &mut eom).unwrap();
        assert_eq!(eom, reference_predict(&layers, bits.bits(), &raster), "case {case}");
        distinct_maps.insert(eom.cells().to_vec());
    }
    // The draws reach different maps, not one saturated constant.
    assert!(distinct_maps.len() > 6, "{}", distinct_maps.len());
}

/// One past the limit is refused: a bias with one unit less headroom than
/// the worst-case input needs, anywhere in any conv or the head.
#[test]
fn one_past_the_accumulation_limit_is_refused() {
    let mut rng = SmallRng::seed_from_u64(17);
    for case in 0..20 {
        let bits = if case % 2 == 0 {
            ActivationBits::INT12
        } else {
            ActivationBits::INT8
        };
        let mut layers = extreme_layers(&mut rng, bits);
        let candidates: Vec<usize> = (0..arch::LAYER_COUNT)
            .filter(|&i| matches!(LAYERS[i].kind, LayerKind::Conv | LayerKind::Head))
            .collect();
        let index = candidates[rng.random_range(0..candidates.len())];
        let l = LAYERS[index];
        let channel = rng.random_range(0..l.out_channels);
        let depth = l.in_channels * l.kernel * l.kernel;
        let p = &mut layers[index];
        let abs_sum: i64 = if l.kind == LayerKind::Conv {
            p.sections[0][2 * depth * channel..2 * depth * (channel + 1)]
                .chunks_exact(2)
                .map(|w| (i16::from_le_bytes([w[0], w[1]]) as i64).abs())
                .sum()
        } else {
            p.sections[0].iter().map(|&w| (w as i8 as i64).abs()).sum()
        };
        let headroom = i32::MAX as i64 - abs_sum * (bits.magnitude() as i64 + (p.input_zero_point as i64).abs());
        let past = if rng.random() { headroom + 1 } else { -headroom - 1 };
        p.sections[1][4 * channel..4 * channel + 4].copy_from_slice(&(past as i32).to_le_bytes());
        assert_eq!(
            Weights::parse(&blob::encode(&layers, bits)).unwrap_err(),
            eomap::Error::AccumulatorRange {
                layer: index as u8,
                channel: channel as u16
            },
            "case {case}"
        );
    }
}

/// The cells' distributions read once give the maps of every decision, as
/// the head run at each: with and without prior offsets, a tie margin and
/// a floor.
#[test]
fn head_distributions_give_every_decisions_map() {
    use eomap::ops::cdf_head::{self, TieMargin};
    let mut raster = Raster::new();
    raster.draw(&scene()).unwrap();
    let mut ws = Box::new(Workspace::new());
    let bits = ActivationBits::INT12;
    let plain = random_layers_with_head(6, bits, arch::HeadKind::Distribution);
    let mut with_offsets = plain.clone();
    let mut rng = SmallRng::seed_from_u64(78);
    with_offsets[arch::HEAD_LAYER].sections[1].extend(
        (0..cdf_head::PRIOR_OFFSETS_BYTES / 4).flat_map(|_| rng.random_range(-400_000i32..400_000).to_le_bytes()),
    );
    for layers in [plain, with_offsets] {
        let bytes = blob::encode(&layers, bits);
        for floor in [None, Some(Floor::plain(1)), Some(Floor::dilated(1, 2))] {
            let model = Model::new(Weights::parse(&bytes).unwrap().with_floor(floor).unwrap());
            model.predict(&raster, &mut ws, &mut Eom::free()).unwrap();
            let mut distributions = vec![[0i32; cdf_head::BINS]; eomap::geometry::CELLS];
            model.head_distributions(&raster, &ws, &mut distributions).unwrap();
            for (lambda, base, per_step) in [(0.004, 0, 0), (0.0005, 1024, 192), (0.05, 1 << 20, 1 << 12)] {
                let at = eomap::Decision {
                    tradeoff: cdf_head::tradeoff_q24(lambda).unwrap(),
                    tie_margin: TieMargin { base, per_step },
                };
                let (mut direct, mut read) = (Eom::free(), Eom::free());
                model.map_at_decision(&raster, &ws, at, &mut direct).unwrap();
                model
                    .map_from_distributions(&raster, &distributions, at, &mut read)
                    .unwrap();
                assert_eq!(read, direct, "λ {lambda}, margin {base} + {per_step}, floor {floor:?}");
            }
            assert!(model.head_distributions(&raster, &ws, &mut distributions[1..]).is_err());
        }
    }
}
