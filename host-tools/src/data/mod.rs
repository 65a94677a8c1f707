//! Data: world scenes (simulated, or imported from recorded traffic by
//! [`import`]), the samples made from them, and the shards they are stored in.
//! Depends on [`crate::io`] and the kernel only.

pub mod dataset;
pub mod import;
pub mod sample;
pub mod shard;
pub mod sim;
pub mod world;
