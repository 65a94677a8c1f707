//! Data: world scenes (simulated or imported from the Waymo Open Motion
//! Dataset), the samples made from them, and the shards they are stored in.
//! Depends on [`crate::io`] and the kernel only.

pub mod dataset;
pub mod import;
pub mod sample;
pub mod shard;
pub mod sim;
pub mod world;
