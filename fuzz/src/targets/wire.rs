//! Scene wire decode, then rasterization and the planner query.

use crate::{variant, Outcome, Rng, Target};
use eomap::geometry::HISTORY_LEN;
use eomap::scene::wire::{self, Scenes};
use eomap::scene::Pose;
use eomap::{Eom, Raster, Scene};
use std::cell::RefCell;

/// `Scenes::parse` → `decode` → `Raster::draw` → `Eom::first_conflict`.
pub struct WireTarget {
    seeds: Vec<Vec<u8>>,
}

thread_local! {
    static SCENE: RefCell<Box<Scene>> = RefCell::new(Box::new(Scene::new(4.6, 1.9)));
}

impl WireTarget {
    /// Seeds: simulated scenes (one and three to a container) and, where the
    /// shared data is present, scenes of the real WOMD scenario.
    pub fn new() -> Self {
        let mut seeds = Vec::new();
        for (n, seed) in [(1, 3), (3, 4)] {
            if let Ok(scenes) = eomap_tools::firmware::pick_scenes(None, n, seed) {
                seeds.push(wire::encode(&scenes));
            }
        }
        if let Some(path) = super::tfrecord::womd_path() {
            let worlds = eomap_tools::data::import::womd::read_file(&path).unwrap_or_default();
            if let Ok(scenes) = eomap_tools::firmware::pick_scenes_of(&worlds, 2) {
                seeds.push(wire::encode(&scenes));
            }
        }
        Self { seeds }
    }
}

impl Default for WireTarget {
    fn default() -> Self {
        Self::new()
    }
}

impl Target for WireTarget {
    fn name(&self) -> &'static str {
        "wire"
    }
    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }
    fn hot(&self, input: &[u8]) -> Vec<std::ops::Range<usize>> {
        // Counts, classes and sizes sit everywhere: the whole input is hot.
        vec![0..input.len()]
    }
    fn fix_up(&self, input: &mut Vec<u8>, rng: &mut Rng) {
        if !rng.one_in(16) {
            super::fix_crc_trailer(input, 8, rng);
        }
    }
    fn run(&self, input: &[u8]) -> Outcome {
        let scenes = match Scenes::parse(input) {
            Ok(s) => s,
            Err(e) => return variant(&e),
        };
        SCENE.with(|scene| {
            let scene = &mut **scene.borrow_mut();
            let mut raster = Raster::new();
            let mut last = String::from("Ok, empty");
            for i in 0..scenes.len().min(4) {
                if let Err(e) = scenes.decode(i, scene) {
                    return format!("decode: {}", variant(&e));
                }
                if let Err(e) = raster.draw(scene) {
                    return format!("draw: {}", variant(&e));
                }
                // The planner's query along the first agent's poses (as damaged as the input).
                let path: Vec<Pose> = scene
                    .agents
                    .first()
                    .map(|a| (0..HISTORY_LEN).rev().filter_map(|k| a.pose_ago(k)).collect())
                    .unwrap_or_default();
                let eom = Eom::free();
                last = match eom.first_conflict(&path, 4.6, 1.9, 1) {
                    Ok(_) => "Ok, queried".into(),
                    Err(e) => format!("query: {}", variant(&e)),
                };
            }
            last
        })
    }
}
