//! The fuzz targets, one per input kind eomap reads.

pub mod blob;
pub mod recorded;
pub mod shard;
pub mod tfrecord;
pub mod wire;

use crate::Target;

/// A target with its seeds built, or why it cannot run here.
pub type Built = Result<Box<dyn Target>, String>;

/// Every target, seeds built (the TFRecord target only where the shared
/// WOMD scenario is present; `Err` says why not).
pub fn all() -> Vec<(&'static str, Built)> {
    vec![
        ("blob", Ok(Box::new(blob::BlobTarget::new()) as Box<dyn Target>)),
        ("wire", Ok(Box::new(wire::WireTarget::new()))),
        (
            "tfrecord",
            tfrecord::TfRecordTarget::new().map(|t| Box::new(t) as Box<dyn Target>),
        ),
        ("shard", Ok(Box::new(shard::ShardTarget::new()))),
        ("womd-json", Ok(Box::new(recorded::WomdJsonTarget::new()))),
        ("pickle", Ok(Box::new(recorded::PickleTarget::new()))),
    ]
}

/// A CRC-32 trailer (the blob's and the scene wire's framing) recomputed over
/// everything before it, and with probability 1/2 the length field at
/// `length_at` set to the input's length first.
pub(crate) fn fix_crc_trailer(input: &mut [u8], length_at: usize, rng: &mut crate::Rng) {
    let len = input.len();
    if len < 4 {
        return;
    }
    if rng.one_in(2) {
        if let Some(field) = input.get_mut(length_at..length_at + 4) {
            field.copy_from_slice(&(len as u32).to_le_bytes());
        }
    }
    // crc32fast computes the same CRC-32 (IEEE) as the kernel, with SIMD: the
    // fix-up should cost the campaign less than the parse it feeds.
    let crc = crc32fast::hash(&input[..len - 4]);
    input[len - 4..].copy_from_slice(&crc.to_le_bytes());
}
