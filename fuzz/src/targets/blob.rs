//! Blob parse, then inference with every blob that parses.

use crate::{variant, Outcome, Rng, Target};
use eomap::arch::LAYER_COUNT;
use eomap::blob::{HEADER_BYTES, RECORD_BYTES};
use eomap::{Eom, Model, Raster, Weights, Workspace};
use std::cell::RefCell;

/// `Weights::parse`, then `Model::predict` on a real raster when it accepts.
pub struct BlobTarget {
    seeds: Vec<Vec<u8>>,
    raster: Raster,
}

thread_local! {
    static WORKSPACE: RefCell<Box<Workspace>> = RefCell::new(Box::default());
}

impl BlobTarget {
    /// Seeds: the shipped blob, two random valid ones at its 12 bits and one int8.
    pub fn new() -> Self {
        let scenes = eomap_tools::firmware::pick_scenes(None, 1, 7).unwrap_or_default();
        let mut raster = Raster::new();
        if let Some(scene) = scenes.first() {
            let _ = raster.draw(scene);
        }
        Self {
            seeds: vec![
                eomap::BUNDLED_BLOB.to_vec(),
                eomap::blob::testing::random_blob(1),
                eomap::blob::testing::random_blob(2),
                eomap::blob::testing::random_blob_with(3, eomap::ops::ActivationBits::INT8),
            ],
            raster,
        }
    }
}

impl Default for BlobTarget {
    fn default() -> Self {
        Self::new()
    }
}

impl Target for BlobTarget {
    fn name(&self) -> &'static str {
        "blob"
    }
    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }
    fn hot(&self, input: &[u8]) -> Vec<std::ops::Range<usize>> {
        // The header and records, and the first bytes of every section
        // (biases, multipliers, tables), where the parser's rules live.
        let records = HEADER_BYTES + RECORD_BYTES * LAYER_COUNT;
        let mut hot = vec![0..records.min(input.len())];
        if let Ok(w) = Weights::parse(input) {
            let base = input.as_ptr() as usize;
            for r in w.layers() {
                for s in r.sections.iter().filter(|s| !s.is_empty()) {
                    let start = s.as_ptr() as usize - base;
                    hot.push(start..start + s.len().min(64));
                }
            }
        }
        hot
    }
    fn fix_up(&self, input: &mut Vec<u8>, rng: &mut Rng) {
        // Mostly repaired: the checksum alone stops everything else.
        if !rng.one_in(16) {
            super::fix_crc_trailer(input, 8, rng);
        }
    }
    fn run(&self, input: &[u8]) -> Outcome {
        match Weights::parse(input) {
            Err(e) => variant(&e),
            Ok(weights) => WORKSPACE.with(|ws| {
                let mut eom = Eom::free();
                match Model::new(weights).predict(&self.raster, &mut ws.borrow_mut(), &mut eom) {
                    Ok(()) => "Ok, predicted".into(),
                    Err(e) => format!("Ok, predict: {}", variant(&e)),
                }
            }),
        }
    }
}
