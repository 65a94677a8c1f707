//! `eomap firmware`: the Cortex-M7 firmware under QEMU against the host.

use crate::io::{persist_all, PendingFile};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// Build the Cortex-M7 firmware with baked scenes, run it under QEMU, compare with the host.
#[derive(Args, Clone, Debug)]
pub struct FirmwareArgs {
    /// World scenes (JSON lines, as `simulate --scenes-out` writes); default: a fresh simulation.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Number of scenes to bake in.
    #[arg(long, default_value_t = 8, value_parser = firmware_scenes)]
    pub scenes: usize,
    /// Blob to run (default: `weights/eomap-int8.bin` as it is on disk, else the one compiled in).
    #[arg(long)]
    pub blob: Option<PathBuf>,
    /// Seed of the fresh simulation.
    #[arg(long, default_value_t = 9001)]
    pub seed: u64,
    /// The blob's signature file (default: BLOB.sig beside it).
    #[arg(long)]
    pub sig: Option<PathBuf>,
    /// The public key the firmware trusts and bakes in (default: the repository's
    /// test key, `keys/test-signing.pub`: for examples only).
    #[arg(long = "pub")]
    pub public: Option<PathBuf>,
    /// Also write what was measured as JSON (`firmware::FirmwareReport`):
    /// per-layer instructions, the medians, the memory of both firmwares.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

impl FirmwareArgs {
    /// Whether every firmware digest equals the host's.
    pub fn run(&self) -> Result<bool> {
        let mut json_out = PendingFile::create_optional(self.json.as_deref())?;
        let report = crate::firmware::firmware(
            self.data.as_deref(),
            self.scenes,
            self.blob.as_deref(),
            self.seed,
            self.sig.as_deref(),
            self.public.as_deref(),
        )?;
        if let Some(file) = json_out.as_mut() {
            file.set(serde_json::to_string_pretty(&report)?.as_bytes())?;
        }
        persist_all([json_out])?;
        Ok(report.all_equal)
    }
}

/// Scenes baked into the firmware: 1 to 64 (they live in its flash).
fn firmware_scenes(s: &str) -> Result<usize, String> {
    let n = crate::flags::at_least_one(s)?;
    if n > 64 {
        return Err("at most 64 scenes fit the firmware".into());
    }
    Ok(n)
}
