//! Whole-network inference: the planned, fast path against a plain
//! interpreter of the spec built from the reference ops.

use eomap::arch::{self, LayerKind, ATTENTION_POSITIONS, INPUT, LAYERS, NONE};
use eomap::geometry::{CELLS, HISTORY_LEN};
use eomap::model::{params, WORKSPACE_BYTES};
use eomap::ops::{add, attention, conv, head, pool, upsample};
use eomap::scene::{AgentClass, Lane, Pose, Track};
use eomap::{blob::random_blob, geometry::Point, Eom, Model, Raster, Scene, Weights, Workspace};
use fixed::types::U5F3;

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
