//! Signed weight blobs on the host: key pairs, signatures, checks, with the
//! device's own verifier ([`eomap_verify`]) and its signature file format.
//!
//! Key files are raw bytes: a secret key is the 32-byte Ed25519 seed
//! (`*.key`, written owner-only, never printed), a public key the 32-byte
//! point (`*.pub`, what firmware bakes in). `keys/test-signing.key` is the
//! project's **test key**: it is public, it signs the shipped blob so that
//! the examples and tests run, and it must never sign weights for a vehicle.

use anyhow::{bail, Context, Result};
use eomap_verify::{PUBLIC_KEY_BYTES, SIGNATURE_FILE_BYTES};
use std::path::{Path, PathBuf};

/// Largest blob file read: a blob for this architecture is under 256 KiB and
/// must fit the Cortex-M7's flash; a file past this bound is refused unread.
pub const MAX_BLOB_BYTES: u64 = 1 << 20;

/// The repository's test key pair (public: for tests and examples only).
pub fn test_key_paths() -> (PathBuf, PathBuf) {
    let keys = Path::new(env!("CARGO_MANIFEST_DIR")).join("../keys");
    (keys.join("test-signing.key"), keys.join("test-signing.pub"))
}

fn read_32(path: &Path, what: &str) -> Result<[u8; 32]> {
    let bytes = crate::io::read_bounded(path, 64, what)?;
    bytes.as_slice().try_into().map_err(|_| {
        anyhow::anyhow!(
            "{}: a {what} is 32 bytes, this file has {}",
            path.display(),
            bytes.len()
        )
    })
}

/// A secret key file; a warning on stderr when others may read it.
pub fn read_secret_key(path: &Path) -> Result<[u8; 32]> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path)
            .with_context(|| format!("cannot read secret key {}", path.display()))?
            .permissions()
            .mode();
        if mode & 0o077 != 0 && path != test_key_paths().0 {
            eprintln!(
                "warning: {} is readable by others (mode {:o}): a secret key should be 0600",
                path.display(),
                mode & 0o777
            );
        }
    }
    read_32(path, "secret key")
}

/// Largest signature file read: one is 80 bytes; a larger file is refused
/// by the verifier by name (`SignatureTrailingBytes`), up to this bound.
pub const MAX_SIGNATURE_BYTES: u64 = 4096;

/// A signature file's bytes, as the verifier takes them.
pub fn read_signature(path: &Path) -> Result<Vec<u8>> {
    crate::io::read_bounded(path, MAX_SIGNATURE_BYTES, "signature")
}

/// A public key file.
pub fn read_public_key(path: &Path) -> Result<[u8; PUBLIC_KEY_BYTES]> {
    read_32(path, "public key")
}

/// A new key pair in `dir`: `eomap-signing.key` (owner-only) and
/// `eomap-signing.pub`. Existing key files are never replaced.
pub fn keygen(dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let (secret_path, public_path) = (dir.join("eomap-signing.key"), dir.join("eomap-signing.pub"));
    for p in [&secret_path, &public_path] {
        if p.exists() {
            bail!(
                "{} exists: a key is never replaced (remove it yourself if you mean to)",
                p.display()
            );
        }
    }
    let mut secret = [0u8; 32];
    getrandom::fill(&mut secret).map_err(|e| anyhow::anyhow!("no randomness from the system: {e}"))?;
    let public = eomap_verify::public_key(&secret);
    let mut s = crate::io::PendingFile::create(&secret_path)?;
    let mut p = crate::io::PendingFile::create(&public_path)?;
    s.set(&secret)?;
    p.set(&public)?;
    s.persist_private()?;
    p.persist()?;
    Ok((secret_path, public_path))
}

/// The signature file of `blob` under the secret key at `key`.
pub fn sign(blob: &[u8], key: &Path) -> Result<[u8; SIGNATURE_FILE_BYTES]> {
    let secret = read_secret_key(key)?;
    Ok(eomap_verify::sign(blob, &secret).to_bytes())
}

/// Checks a blob file against its signature file and a public key file,
/// exactly as the device does; `Ok(Err(_))` says why it is refused.
pub fn verify_files(blob: &Path, sig: &Path, public: &Path) -> Result<std::result::Result<(), eomap_verify::Error>> {
    let blob = crate::io::read_bounded(blob, MAX_BLOB_BYTES, "blob")?;
    let signature = read_signature(sig)?;
    let key = read_public_key(public)?;
    Ok(eomap_verify::VerifiedBlob::verify(&blob, &signature, &key).map(|_| ()))
}

/// The signature file that goes beside `blob_path`: `BLOB.sig`.
pub fn signature_path(blob_path: &Path) -> PathBuf {
    let mut name = blob_path.as_os_str().to_owned();
    name.push(".sig");
    PathBuf::from(name)
}
