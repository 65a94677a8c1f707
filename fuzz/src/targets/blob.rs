//! Signed blobs: the signature check (the input's last
//! [`SIGNATURE_FILE_BYTES`] are the signature file, mutated like the rest),
//! then, whatever it says, the parse and inference with every blob that
//! parses (the parser must hold on unsigned bytes too).

use crate::{variant, Outcome, Rng, Target};
use eomap::arch::LAYER_COUNT;
use eomap::blob::{HEADER_BYTES, RECORD_BYTES};
use eomap::{Eom, Model, Raster, Weights, Workspace};
use eomap_verify::{VerifiedBlob, SIGNATURE_FILE_BYTES};
use std::cell::RefCell;

/// `Weights::parse`, then `Model::predict` on a real raster when it accepts.
pub struct BlobTarget {
    seeds: Vec<Vec<u8>>,
    raster: Raster,
    public_key: [u8; 32],
}

/// The blob part and the signature part of an input.
fn split(input: &[u8]) -> (&[u8], &[u8]) {
    input.split_at(input.len().saturating_sub(SIGNATURE_FILE_BYTES))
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
        // Each seed signed with the repository's test key (public, for tests).
        let (key, public) = eomap_tools::signing::test_key_paths();
        let secret = eomap_tools::signing::read_secret_key(&key).unwrap_or_default();
        let public_key = eomap_tools::signing::read_public_key(&public).unwrap_or_default();
        let signed = |blob: Vec<u8>| [blob.as_slice(), &eomap_verify::sign(&blob, &secret).to_bytes()].concat();
        Self {
            seeds: vec![
                signed(eomap::BUNDLED_BLOB.to_vec()),
                signed(eomap::blob::testing::random_blob(1)),
                signed(eomap::blob::testing::random_blob(2)),
                signed(eomap::blob::testing::random_blob_with(
                    3,
                    eomap::ops::ActivationBits::INT8,
                )),
            ],
            raster,
            public_key,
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
        // The header and records, the first bytes of every section
        // (biases, multipliers, tables), where the parser's rules live, and the signature.
        let (blob, _) = split(input);
        let records = HEADER_BYTES + RECORD_BYTES * LAYER_COUNT;
        let mut hot = vec![0..records.min(blob.len()), blob.len()..input.len()];
        let input = blob;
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
        if !rng.one_in(16) && input.len() > SIGNATURE_FILE_BYTES {
            let at = input.len() - SIGNATURE_FILE_BYTES;
            super::fix_crc_trailer(&mut input[..at], 8, rng);
        }
    }
    fn run(&self, input: &[u8]) -> Outcome {
        let (input, signature) = split(input);
        // Never a panic, whatever the bytes; accepted only when untouched.
        if VerifiedBlob::verify(input, signature, &self.public_key).is_ok() {
            return match Weights::parse(input) {
                Ok(_) => "Ok, signed".into(),
                Err(e) => format!("signed but refused: {}", variant(&e)),
            };
        }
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
