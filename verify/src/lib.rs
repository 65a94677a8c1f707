//! # eomap-verify: only our weights run
//!
//! A weights blob carries a CRC-32: it catches a flipped bit, not a forged
//! file, and every blob that parses computes exactly, so a blob that calls
//! every cell free would run. This crate checks an Ed25519 signature over
//! the blob's bytes **before** the kernel parses them, on the device, with
//! no heap: [`VerifiedBlob::verify`] is the only way to a [`VerifiedBlob`],
//! and the examples build their models from nothing else.
//!
//! It lives beside the kernel so that the kernel itself keeps to its four
//! dependencies; the verifier is `ed25519-dalek` (no_std, no alloc, strict
//! verification: no malleable signatures, no small-order keys).
//!
//! ## The signature file (`.sig`, [`SIGNATURE_FILE_BYTES`] bytes)
//!
//! ```text
//! offset  size  field
//! 0       4     magic "EOSG"
//! 4       2     format version (1), little-endian
//! 6       2     reserved, 0
//! 8       8     key id: the first 8 bytes of SHA-512 of the signer's public key
//! 16      64    Ed25519 signature of every byte of the blob
//! ```
//!
//! The key id is what tells a blob signed by *another* key
//! ([`Error::WrongKey`]) from a blob that was changed after it was signed
//! ([`Error::BadSignature`]): Ed25519 alone cannot tell the two apart. It is
//! not trusted for anything else; the signature is checked against the
//! public key the firmware holds, never one the file names.

#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

use ed25519_dalek::{Signature, VerifyingKey};
use sha2::{Digest, Sha512};

/// Bytes of an Ed25519 public key.
pub const PUBLIC_KEY_BYTES: usize = 32;
/// Bytes of an Ed25519 signature.
pub const SIGNATURE_BYTES: usize = 64;
/// Bytes of a signature file.
pub const SIGNATURE_FILE_BYTES: usize = 16 + SIGNATURE_BYTES;
/// The signature file's magic.
pub const MAGIC: [u8; 4] = *b"EOSG";
/// The signature file format this crate reads and writes.
pub const VERSION: u16 = 1;

/// Why a blob was refused before it was parsed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Error {
    /// The signature file is shorter than [`SIGNATURE_FILE_BYTES`].
    SignatureTruncated,
    /// The signature file is longer than [`SIGNATURE_FILE_BYTES`].
    SignatureTrailingBytes,
    /// No "EOSG" magic, or a format version this crate does not read.
    SignatureFormat,
    /// The public key is not a valid Ed25519 key (not a point, or of small order).
    BadPublicKey,
    /// The blob was signed by another key than the one given.
    WrongKey,
    /// The signature does not hold for these bytes: the blob was changed
    /// after it was signed, or the signature was.
    BadSignature,
}

impl core::fmt::Display for Error {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::SignatureTruncated => "the signature file is truncated",
            Self::SignatureTrailingBytes => "the signature file has bytes past its end",
            Self::SignatureFormat => "not an eomap signature file (magic or version)",
            Self::BadPublicKey => "the public key is not a valid Ed25519 key",
            Self::WrongKey => "the blob was signed by another key",
            Self::BadSignature => "the signature does not match the blob (changed after signing)",
        })
    }
}

/// The key id of a public key: the first 8 bytes of its SHA-512.
pub fn key_id(public_key: &[u8; PUBLIC_KEY_BYTES]) -> [u8; 8] {
    let digest = Sha512::digest(public_key);
    let mut id = [0u8; 8];
    for (o, d) in id.iter_mut().zip(digest.iter()) {
        *o = *d;
    }
    id
}

/// A parsed signature file: the signer's key id and the signature.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SignatureFile {
    /// [`key_id`] of the signer's public key.
    pub key_id: [u8; 8],
    /// The Ed25519 signature of the blob.
    pub signature: [u8; SIGNATURE_BYTES],
}

impl SignatureFile {
    /// Checked parsing: the length, the magic and the version.
    pub fn parse(bytes: &[u8]) -> Result<Self, Error> {
        if bytes.len() < SIGNATURE_FILE_BYTES {
            return Err(Error::SignatureTruncated);
        }
        if bytes.len() > SIGNATURE_FILE_BYTES {
            return Err(Error::SignatureTrailingBytes);
        }
        let field = |range: core::ops::Range<usize>| bytes.get(range).unwrap_or(&[]);
        if field(0..4) != MAGIC || field(4..6) != VERSION.to_le_bytes() || field(6..8) != [0, 0] {
            return Err(Error::SignatureFormat);
        }
        let mut key_id = [0u8; 8];
        key_id.copy_from_slice(field(8..16));
        let mut signature = [0u8; SIGNATURE_BYTES];
        signature.copy_from_slice(field(16..SIGNATURE_FILE_BYTES));
        Ok(Self { key_id, signature })
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> [u8; SIGNATURE_FILE_BYTES] {
        let mut out = [0u8; SIGNATURE_FILE_BYTES];
        let parts: [&[u8]; 5] = [&MAGIC, &VERSION.to_le_bytes(), &[0, 0], &self.key_id, &self.signature];
        let mut at = 0;
        for part in parts {
            for (o, b) in out.iter_mut().skip(at).zip(part) {
                *o = *b;
            }
            at += part.len();
        }
        out
    }
}

/// Blob bytes whose signature held for the firmware's public key: the only
/// input [`VerifiedBlob::weights`] parses.
#[derive(Clone, Copy, Debug)]
pub struct VerifiedBlob<'a> {
    bytes: &'a [u8],
}

impl<'a> VerifiedBlob<'a> {
    /// Checks `signature_file` (its format, the signer's key id, then the
    /// Ed25519 signature, strictly) over every byte of `blob`, for
    /// `public_key`. Nothing of the blob is parsed before it holds.
    pub fn verify(blob: &'a [u8], signature_file: &[u8], public_key: &[u8; PUBLIC_KEY_BYTES]) -> Result<Self, Error> {
        let file = SignatureFile::parse(signature_file)?;
        let key = VerifyingKey::from_bytes(public_key).map_err(|_| Error::BadPublicKey)?;
        if key.is_weak() {
            return Err(Error::BadPublicKey);
        }
        if file.key_id != key_id(public_key) {
            return Err(Error::WrongKey);
        }
        let signature = Signature::from_bytes(&file.signature);
        key.verify_strict(blob, &signature).map_err(|_| Error::BadSignature)?;
        Ok(Self { bytes: blob })
    }

    /// The verified bytes.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// The kernel's weights, parsed from the verified bytes (all of the
    /// kernel's checks still apply: a signed blob must also be a valid one).
    pub fn weights(&self) -> Result<eomap::Weights<'a>, eomap::Error> {
        eomap::Weights::parse(self.bytes)
    }
}

/// Signs `blob` with the Ed25519 secret key `secret` (its 32-byte seed):
/// the signature file [`VerifiedBlob::verify`] takes. Host side only
/// (`eomap sign`, `eomap quantize --sign`): firmware never holds a secret.
#[cfg(feature = "sign")]
pub fn sign(blob: &[u8], secret: &[u8; 32]) -> SignatureFile {
    use ed25519_dalek::Signer;
    let key = ed25519_dalek::SigningKey::from_bytes(secret);
    SignatureFile {
        key_id: key_id(&key.verifying_key().to_bytes()),
        signature: key.sign(blob).to_bytes(),
    }
}

/// The public key of the secret key `secret` (its 32-byte seed).
#[cfg(feature = "sign")]
pub fn public_key(secret: &[u8; 32]) -> [u8; PUBLIC_KEY_BYTES] {
    ed25519_dalek::SigningKey::from_bytes(secret).verifying_key().to_bytes()
}
