//! `eomap upgrade-blob` and `export-onnx`: the models in other formats.

use crate::eval::methods::read_blob;
use crate::io::PendingFile;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// Rewrite an older blob (format 1 or 2) in the current format: the same
/// numbers, so the same maps, bit for bit. The result is checked by the
/// parser before it is written.
#[derive(Args, Clone, Debug)]
pub struct UpgradeBlobArgs {
    /// The older blob.
    #[arg(long)]
    pub input: PathBuf,
    /// Where the upgraded blob goes.
    #[arg(long)]
    pub out: PathBuf,
}

impl UpgradeBlobArgs {
    /// Upgrades the blob.
    pub fn run(&self) -> Result<()> {
        let (input, out) = (self.input.as_path(), self.out.as_path());
        let mut pending = PendingFile::create(out)?;
        let old = read_blob(input)?;
        let new = eomap::blob::upgrade(&old).map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
        eomap::Weights::parse(&new)
            .map_err(|e| anyhow::anyhow!("{}: the upgraded blob is refused: {e}", input.display()))?;
        pending.set(&new)?;
        pending.persist()?;
        println!(
            "{} (version {}) -> {} (version {})",
            input.display(),
            u16::from_le_bytes([old[4], old[5]]),
            out.display(),
            u16::from_le_bytes([new[4], new[5]])
        );
        Ok(())
    }
}

/// The float model as an ONNX graph (opset 17).
#[derive(Args, Clone, Debug)]
pub struct ExportOnnxArgs {
    /// Float weights (safetensors).
    #[arg(long)]
    pub weights: PathBuf,
    /// Where the ONNX file goes.
    #[arg(long)]
    pub out: PathBuf,
}

impl ExportOnnxArgs {
    /// Writes the graph.
    pub fn run(&self) -> Result<()> {
        crate::float::onnx::export(&self.weights, &self.out)
    }
}
