//! Whole-network inference: the planned, fast path against a plain
//! interpreter of the spec built from the reference ops.

use eomap::arch::{self, LayerKind, ATTENTION_POSITIONS, INPUT, LAYERS, NONE};
use eomap::geometry::{CELLS, HISTORY_LEN};
use eomap::model::{params, WORKSPACE_BYTES};
use eomap::ops::{add, attention, conv, head, pool, upsample};
use eomap::scene::{AgentClass, Lane, Pose, Track};
use eomap::{blob, quant};
use eomap::{blob::testing::random_blob, geometry::Point, Eom, Model, Raster, Scene, Weights, Workspace};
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

/// The spec interpreted with reference ops, one `Vec` per layer.
fn reference_predict(weights: &Weights<'_>, raster: &Raster) -> Eom {
    let mut outputs: Vec<Vec<i8>> = Vec::new();
    let mut attention_weights = vec![0u16; ATTENTION_POSITIONS];
    let mut eom = Eom::free();
    for (i, layer) in LAYERS.iter().enumerate() {
        let r = weights.layer(i).unwrap();
        let get = |input: u8| -> Vec<i8> {
            match input {
                INPUT => raster.as_slice().to_vec(),
                NONE => Vec::new(),
                j => outputs[j as usize].clone(),
            }
        };
        let (a, b) = (get(layer.inputs[0]), get(layer.inputs[1]));
        let from = LAYERS.get(layer.inputs[0] as usize).map_or(layer.size, |l| l.size);
        let mut out = vec![0i8; layer.output_bytes()];
        match layer.kind {
            LayerKind::Conv => {
                let parts: Vec<&[i8]> = [&a[..], &b[..]].into_iter().filter(|t| !t.is_empty()).collect();
                conv::conv2d_reference(&params::conv(layer, r), &parts, &mut out).unwrap();
            }
            LayerKind::MaxPool => pool::max_pool_2x2_reference(layer.in_channels, from, &a, &mut out).unwrap(),
            LayerKind::Upsample => upsample::upsample_2x_reference(layer.in_channels, from, &a, &mut out).unwrap(),
            LayerKind::Add => add::add_reference(&params::add(r), &a, &b, &mut out).unwrap(),
            LayerKind::Softmax => {
                // The softmax has no second integer implementation: its fast path is checked
                // against f64 in tests/ops.rs; here it supplies W to the reference gate.
                let mut logits = vec![0i32; ATTENTION_POSITIONS];
                attention::softmax(&params::softmax(layer, r), &a, &b, &mut logits, &mut attention_weights).unwrap();
            }
            LayerKind::Gate => attention::gate_reference(&params::gate(r), &a, &attention_weights, &mut out).unwrap(),
            LayerKind::Head => head::head_reference(&params::head(layer, r), &a, eom.cells_mut()).unwrap(),
        }
        outputs.push(out);
    }
    eomap::model::clear_known_occupied(raster, &mut eom);
    eom
}

#[test]
fn planned_inference_equals_the_reference_interpreter() {
    let mut raster = Raster::new();
    raster.draw(&scene()).unwrap();
    let mut ws = Box::new(Workspace::new());
    for seed in 0..3 {
        let bytes = random_blob(seed);
        let weights = Weights::parse(&bytes).unwrap();
        let model = Model::new(weights);
        let mut eom = Eom::free();
        model.predict(&raster, &mut ws, &mut eom).unwrap();
        let expected = reference_predict(&weights, &raster);
        assert_eq!(eom, expected, "seed {seed}");
        // Not a constant map: the random network reacts to its input.
        let distinct: std::collections::BTreeSet<U5F3> = eom.cells().iter().copied().collect();
        assert!(distinct.len() > 3, "seed {seed}: {distinct:?}");
        // Deterministic, whatever the workspace held before.
        let mut again = Eom::free();
        model.predict(&raster, &mut ws, &mut again).unwrap();
        assert_eq!(again, eom);
    }
}

#[test]
fn workspace_is_within_a_tenth_of_the_least_possible() {
    let scratch = ATTENTION_POSITIONS * (4 + 2);
    let least = arch::PEAK_LIVE_BYTES + scratch;
    assert!(WORKSPACE_BYTES * 10 <= least * 11, "{WORKSPACE_BYTES} vs {least}");
    assert_eq!(CELLS, 4096);
}

/// A blob with every value drawn up to the limits `Weights::parse` enforces:
/// weights at ±127, zero points anywhere in int8, biases that leave just the
/// headroom the worst-case input needs, multipliers and shifts across
/// TFLite's whole range, random tables.
fn extreme_layers(rng: &mut SmallRng) -> Vec<blob::LayerParams> {
    let base_bytes = random_blob(rng.random());
    let base = Weights::parse(&base_bytes).unwrap();
    let mut layers: Vec<blob::LayerParams> = base.layers().iter().map(blob::LayerParams::from_record).collect();
    let zp_out = output_zero_points(rng);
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
                    let headroom = i32::MAX as i64 - abs_sum * (128 + (p.input_zero_point as i64).abs());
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
                    p.sections[3] = (0..256).map(|_| rng.random_range(0..=head::MAX_BITS)).collect();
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
fn output_zero_points(rng: &mut SmallRng) -> [i32; arch::LAYER_COUNT] {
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
    let drawn: Vec<i32> = (0..=raster).map(|_| rng.random_range(-128..=127)).collect();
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
        let bytes = blob::encode(&extreme_layers(&mut rng));
        let weights = Weights::parse(&bytes).unwrap_or_else(|e| panic!("case {case}: {e}"));
        let values: Vec<i8> = (0..arch::RASTER_BYTES)
            .map(|_| match rng.random_range(0..4) {
                0 => -128,
                1 => 127,
                _ => rng.random(),
            })
            .collect();
        let raster = Raster::from_slice(&values).unwrap();
        let mut eom = Eom::free();
        Model::new(weights).predict(&raster, &mut ws, &mut eom).unwrap();
        assert_eq!(eom, reference_predict(&weights, &raster), "case {case}");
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
        let mut layers = extreme_layers(&mut rng);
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
        let headroom = i32::MAX as i64 - abs_sum * (128 + (p.input_zero_point as i64).abs());
        let past = if rng.random() { headroom + 1 } else { -headroom - 1 };
        p.sections[1][4 * channel..4 * channel + 4].copy_from_slice(&(past as i32).to_le_bytes());
        assert_eq!(
            Weights::parse(&blob::encode(&layers)).unwrap_err(),
            eomap::Error::AccumulatorRange {
                layer: index as u8,
                channel: channel as u16
            },
            "case {case}"
        );
    }
}
