//! `eomap keygen`, `sign` and `verify`: signed weight blobs
//! (`crate::signing`, the device's own verifier `eomap_verify`).

use crate::io::PendingFile;
use crate::signing;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// `eomap keygen`: a new Ed25519 key pair.
#[derive(Args, Clone, Debug)]
pub struct KeygenArgs {
    /// Directory for `eomap-signing.key` (owner-only) and `eomap-signing.pub`.
    #[arg(long)]
    pub out: PathBuf,
}

impl KeygenArgs {
    /// Writes the pair; never replaces a key, never prints the secret.
    pub fn run(&self) -> Result<()> {
        let (secret, public) = signing::keygen(&self.out)?;
        let key = signing::read_public_key(&public)?;
        println!(
            "wrote {} (secret: keep it off every device and out of every repository) and {} (key id {})",
            secret.display(),
            public.display(),
            hex(&eomap_verify::key_id(&key))
        );
        Ok(())
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// `eomap sign`: the signature file of a blob.
#[derive(Args, Clone, Debug)]
pub struct SignArgs {
    /// The blob.
    #[arg(long)]
    pub blob: PathBuf,
    /// The secret key file.
    #[arg(long)]
    pub key: PathBuf,
    /// Where the signature goes (default: BLOB.sig).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

impl SignArgs {
    /// Signs the blob, after checking that the kernel accepts it.
    pub fn run(&self) -> Result<()> {
        let out = self.out.clone().unwrap_or_else(|| signing::signature_path(&self.blob));
        let mut pending = PendingFile::create(&out)?;
        let blob = crate::eval::methods::read_blob(&self.blob)?;
        eomap::Weights::parse(&blob).map_err(|e| {
            anyhow::anyhow!(
                "{}: not a blob the kernel accepts, so not signed: {e}",
                self.blob.display()
            )
        })?;
        pending.set(&signing::sign(&blob, &self.key)?)?;
        pending.persist()?;
        println!("wrote {}", out.display());
        Ok(())
    }
}

/// `eomap verify`: the device's check of a blob, on the host.
#[derive(Args, Clone, Debug)]
pub struct VerifyArgs {
    /// The blob.
    #[arg(long)]
    pub blob: PathBuf,
    /// Its signature file (default: BLOB.sig).
    #[arg(long)]
    pub sig: Option<PathBuf>,
    /// The public key the firmware holds.
    #[arg(long = "pub")]
    pub public: PathBuf,
}

impl VerifyArgs {
    /// Ok(true) when the signature holds, Ok(false) (exit 1) when refused.
    pub fn run(&self) -> Result<bool> {
        let sig = self.sig.clone().unwrap_or_else(|| signing::signature_path(&self.blob));
        match signing::verify_files(&self.blob, &sig, &self.public)? {
            Ok(()) => {
                println!(
                    "{}: the signature holds for {}",
                    self.blob.display(),
                    self.public.display()
                );
                Ok(true)
            }
            Err(e) => {
                println!("{}: refused: {e} ({e:?})", self.blob.display());
                Ok(false)
            }
        }
    }
}
