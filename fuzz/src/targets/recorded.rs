//! The recorded-traffic readers that parse untrusted text and bytes on
//! their own: WOMD JSON (`womd-json`) and ScenarioNet pickles
//! (`pickle`), each through its conversion to scenes and samples.
//!
//! The seeds are small scenarios written here (a car driving down a lane
//! past a road edge, a second one entering the region), not the shared
//! files: those are megabytes, and a campaign wants many executions.

use crate::{Outcome, Rng, Target};
use eomap_tools::data::import::{scenarionet, womd_json, Options, Recording};

/// Steps of the seed scenarios: one window of history and future, and some.
const STEPS: usize = 60;

/// What a recording gives: scenes, then samples at a few present steps.
fn outcome_of(recording: anyhow::Result<Recording>, kinds: &[&str]) -> Outcome {
    let scenes = match recording.and_then(|r| r.into_scenes(Options::default())) {
        Ok(s) => s,
        Err(e) => {
            let text = format!("{e:#}");
            return kinds
                .iter()
                .find(|k| text.contains(*k))
                .map_or("other refusal".to_string(), |k| format!("refused: {k}"));
        }
    };
    let samples: usize = scenes
        .iter()
        .map(|s| {
            eomap_tools::data::import::present_steps(s, 10)
                .filter_map(|t| eomap_tools::data::sample::make_sample(s, t))
                .count()
        })
        .sum();
    format!("Ok, {} samples", if samples > 0 { "some" } else { "no" })
}

/// A WOMD JSON scenario: the SDC and a car 70 m ahead coming the other way.
fn womd_json_seed() -> Vec<u8> {
    let track = |x0: f32, v: f32, heading: f32, id: i64| {
        let pos: Vec<_> = (0..STEPS)
            .map(|t| serde_json::json!({"x": x0 + v * t as f32 * 0.1, "y": 0.0}))
            .collect();
        let vel: Vec<_> = (0..STEPS).map(|_| serde_json::json!({"x": v, "y": 0.0})).collect();
        serde_json::json!({
            "id": id, "type": "vehicle", "length": 4.5, "width": 2.0,
            "position": pos, "velocity": vel,
            "heading": vec![heading; STEPS], "valid": vec![true; STEPS],
        })
    };
    let line = |pts: &[[f32; 2]]| {
        pts.iter()
            .map(|p| serde_json::json!({"x": p[0], "y": p[1]}))
            .collect::<Vec<_>>()
    };
    serde_json::to_vec(&serde_json::json!({
        "name": "seed", "scenario_id": "seed",
        "objects": [track(0.0, 10.0, 0.0, 1), track(110.0, -10.0, std::f32::consts::PI, 2)],
        "roads": [
            {"type": "lane", "geometry": line(&[[-50.0, 0.0], [200.0, 0.0]])},
            {"type": "road_edge", "geometry": line(&[[-50.0, 6.0], [200.0, 6.0]])},
            {"type": "crosswalk", "geometry": line(&[[30.0, -4.0], [34.0, -4.0], [34.0, 4.0], [30.0, 4.0]])},
        ],
        "metadata": {"sdc_track_index": 0},
    }))
    .unwrap_or_default()
}

/// Replaces one node of a JSON tree, chosen at random, with a value readers get wrong.
fn mutate_tree(tree: &mut serde_json::Value, rng: &mut Rng) {
    use serde_json::{json, Value};
    fn count(v: &Value) -> usize {
        1 + match v {
            Value::Array(a) => a.iter().map(count).sum(),
            Value::Object(o) => o.values().map(count).sum(),
            _ => 0,
        }
    }
    let replacement = match rng.below(10) {
        0 => Value::Null,
        1 => json!(-1),
        2 => json!(1e39),
        3 => json!(-1e300),
        4 => json!("x"),
        5 => json!(true),
        6 => json!([]),
        7 => json!({}),
        8 => json!(4_294_967_297u64),
        _ => json!(0),
    };
    let mut k = rng.below(count(tree));
    replace_nth(tree, &mut k, replacement);
}

/// Sets the `n`-th node (pre-order) of `v` to `with`.
fn replace_nth(v: &mut serde_json::Value, n: &mut usize, with: serde_json::Value) -> bool {
    if *n == 0 {
        *v = with;
        return true;
    }
    *n -= 1;
    match v {
        serde_json::Value::Array(a) => {
            for c in a {
                if replace_nth(c, n, with.clone()) {
                    return true;
                }
            }
            false
        }
        serde_json::Value::Object(o) => {
            for c in o.values_mut() {
                if replace_nth(c, n, with.clone()) {
                    return true;
                }
            }
            false
        }
        _ => false,
    }
}

/// A pickle writer (protocol 4) of just what the seed needs.
struct Pickler(Vec<u8>);

// Pickle opcodes read best as the bytes they are.
#[allow(clippy::byte_char_slices)]
impl Pickler {
    fn str(&mut self, s: &str) {
        self.0.push(0x8c);
        self.0.push(s.len() as u8);
        self.0.extend_from_slice(s.as_bytes());
    }
    fn float(&mut self, v: f64) {
        self.0.push(b'G');
        self.0.extend_from_slice(&v.to_be_bytes());
    }
    /// A numpy f8 array through `_reconstruct` and `BUILD`, as numpy pickles it.
    fn array(&mut self, shape: &[usize], data: &[f64]) {
        self.str("numpy.core.multiarray");
        self.str("_reconstruct");
        self.0.push(0x93);
        self.str("numpy");
        self.str("ndarray");
        self.0.push(0x93);
        self.0.extend_from_slice(&[b'K', 0, 0x85]);
        self.0
            .extend_from_slice(&[b'C', 1, b'b', 0x87, b'R', b'(', b'K', 1, b'(']);
        for &d in shape {
            self.0.extend_from_slice(&[b'M', d as u8, (d >> 8) as u8]);
        }
        self.0.extend_from_slice(&[b't']);
        self.str("numpy");
        self.str("dtype");
        self.0.push(0x93);
        self.str("f8");
        self.0.extend_from_slice(&[0x89, 0x88, 0x87, b'R', b'(', b'K', 3]);
        self.str("<");
        self.0.extend_from_slice(&[
            b'N', b'N', b'N', b'J', 0xff, 0xff, 0xff, 0xff, b'J', 0xff, 0xff, 0xff, 0xff, b'K', 0, b't', b'b', 0x89,
        ]);
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.0.push(b'B');
        self.0.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
        self.0.extend_from_slice(&bytes);
        self.0.extend_from_slice(&[b't', b'b']);
    }
}

/// A ScenarioNet scenario with the same two cars, its arrays numpy's.
#[allow(clippy::byte_char_slices)]
fn pickle_seed() -> Vec<u8> {
    let mut p = Pickler(vec![0x80, 4]);
    p.0.extend_from_slice(&[b'}', b'(']);
    p.str("id");
    p.str("seed");
    p.str("metadata");
    p.0.extend_from_slice(&[b'}', b'(']);
    p.str("sdc_id");
    p.str("1");
    p.str("dataset");
    p.str("waymo");
    p.str("sample_rate");
    p.float(0.1);
    p.0.push(b'u');
    p.str("tracks");
    p.0.extend_from_slice(&[b'}', b'(']);
    for (id, x0, v, h) in [("1", 0.0, 10.0, 0.0), ("2", 110.0, -10.0, std::f64::consts::PI)] {
        p.str(id);
        p.0.extend_from_slice(&[b'}', b'(']);
        p.str("type");
        p.str("VEHICLE");
        p.str("state");
        p.0.extend_from_slice(&[b'}', b'(']);
        p.str("position");
        let pos: Vec<f64> = (0..STEPS).flat_map(|t| [x0 + v * t as f64 * 0.1, 0.0, 0.0]).collect();
        p.array(&[STEPS, 3], &pos);
        p.str("heading");
        p.array(&[STEPS], &vec![h; STEPS]);
        p.str("valid");
        p.array(&[STEPS], &vec![1.0; STEPS]);
        p.str("size");
        let size: Vec<f64> = (0..STEPS).flat_map(|_| [4.5, 2.0, 1.5]).collect();
        p.array(&[STEPS, 3], &size);
        p.0.extend_from_slice(&[b'u', b'u']);
    }
    p.0.push(b'u');
    p.str("map_features");
    p.0.extend_from_slice(&[b'}', b'(']);
    p.str("100");
    p.0.extend_from_slice(&[b'}', b'(']);
    p.str("type");
    p.str("LANE_SURFACE_STREET");
    p.str("polyline");
    p.array(&[2, 3], &[-50.0, 0.0, 0.0, 200.0, 0.0, 0.0]);
    p.0.push(b'u');
    p.str("101");
    p.0.extend_from_slice(&[b'}', b'(']);
    p.str("type");
    p.str("ROAD_EDGE_BOUNDARY");
    p.str("polyline");
    p.array(&[2, 3], &[-50.0, 6.0, 0.0, 200.0, 6.0, 0.0]);
    p.0.extend_from_slice(&[b'u', b'u', b'u', b'.']);
    p.0
}

/// `womd_json::parse` → scenes → samples.
pub struct WomdJsonTarget {
    seeds: Vec<Vec<u8>>,
}

impl WomdJsonTarget {
    /// Seeds: the two-car scenario.
    pub fn new() -> Self {
        Self {
            seeds: vec![womd_json_seed()],
        }
    }
}

impl Default for WomdJsonTarget {
    fn default() -> Self {
        Self::new()
    }
}

impl Target for WomdJsonTarget {
    fn name(&self) -> &'static str {
        "womd-json"
    }
    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }
    fn hot(&self, input: &[u8]) -> Vec<std::ops::Range<usize>> {
        vec![0..input.len()]
    }
    fn fix_up(&self, input: &mut Vec<u8>, rng: &mut Rng) {
        // Bytes mutated at random are seldom JSON; half the time the damage
        // is made to the tree instead, so the reader's field checks get it.
        if rng.one_in(2) {
            return;
        }
        let mut tree: serde_json::Value = serde_json::from_slice(input)
            .or_else(|_| serde_json::from_slice(&self.seeds[0]))
            .unwrap_or_default();
        for _ in 0..1 + rng.below(3) {
            mutate_tree(&mut tree, rng);
        }
        *input = serde_json::to_vec(&tree).unwrap_or_default();
    }
    fn run(&self, input: &[u8]) -> Outcome {
        let kinds = [
            "not JSON",
            "objects",
            "roads",
            "sdc_track_index",
            "positions",
            "ego",
            "not a number",
            "size",
        ];
        outcome_of(womd_json::parse(input, "fuzz", "fuzz"), &kinds)
    }
}

/// `scenarionet::parse` (the pickle machine, numpy arrays) → scenes → samples.
pub struct PickleTarget {
    seeds: Vec<Vec<u8>>,
}

impl PickleTarget {
    /// Seeds: the two-car scenario.
    pub fn new() -> Self {
        Self {
            seeds: vec![pickle_seed()],
        }
    }
}

impl Default for PickleTarget {
    fn default() -> Self {
        Self::new()
    }
}

impl Target for PickleTarget {
    fn name(&self) -> &'static str {
        "pickle"
    }
    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }
    fn hot(&self, input: &[u8]) -> Vec<std::ops::Range<usize>> {
        vec![0..input.len()]
    }
    fn fix_up(&self, _input: &mut Vec<u8>, _rng: &mut Rng) {}
    fn run(&self, input: &[u8]) -> Outcome {
        let kinds = [
            "truncated",
            "opcode",
            "mark",
            "stack",
            "memo",
            "numpy",
            "tracks",
            "shape",
            "ego",
            "sdc",
            "time step",
            "UTF-8",
            "map_features",
            "positions",
        ];
        outcome_of(scenarionet::parse(input, "fuzz", "fuzz"), &kinds)
    }
}
