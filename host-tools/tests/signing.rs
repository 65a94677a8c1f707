//! Signed blobs on the host: the shipped blob and its signature verify
//! under the test key; a tampered blob (its CRC fixed up, so it parses), a
//! blob signed by another key and a short signature are each refused with
//! their own error; keys are written owner-only and never replaced;
//! `quantize --sign` signs what it writes.

mod common;

use eomap_tools::signing::{signature_path, test_key_paths};
use std::path::Path;

fn eomap() -> assert_cmd::Command {
    assert_cmd::Command::cargo_bin("eomap").unwrap()
}

fn shipped() -> (Vec<u8>, Vec<u8>, [u8; 32]) {
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/eomap-int8.bin");
    let blob = std::fs::read(&weights).unwrap();
    let sig = std::fs::read(signature_path(&weights)).unwrap();
    let key = eomap_tools::signing::read_public_key(&test_key_paths().1).unwrap();
    (blob, sig, key)
}

/// The blob with one byte changed and its CRC-32 fixed up: the kernel takes it.
fn tampered(blob: &[u8]) -> Vec<u8> {
    let mut t = blob.to_vec();
    let at = t.len() / 2;
    t[at] ^= 0x01;
    let body = t.len() - 4;
    let crc = eomap::crc::crc32(t[..body].iter().copied());
    t[body..].copy_from_slice(&crc.to_le_bytes());
    eomap::Weights::parse(&t).expect("the tampered blob still parses");
    t
}

#[test]
fn only_the_signed_blob_under_its_key_is_accepted() {
    use eomap_verify::{Error, VerifiedBlob};
    let (blob, sig, key) = shipped();
    let verified = VerifiedBlob::verify(&blob, &sig, &key).expect("the shipped blob and its signature verify");
    verified.weights().expect("and the kernel takes it");
    assert_eq!(
        VerifiedBlob::verify(&tampered(&blob), &sig, &key).unwrap_err(),
        Error::BadSignature
    );
    // A key made here signs the same blob: the firmware's key refuses it by name.
    let other = [42u8; 32];
    let foreign = eomap_verify::sign(&blob, &other).to_bytes();
    assert_eq!(
        VerifiedBlob::verify(&blob, &foreign, &key).unwrap_err(),
        Error::WrongKey
    );
    // ... and it verifies under its own key, so the refusal is the key's.
    assert!(VerifiedBlob::verify(&blob, &foreign, &eomap_verify::public_key(&other)).is_ok());
    // A forged key id over another key's signature still fails the signature.
    let mut relabelled = eomap_verify::SignatureFile::parse(&foreign).unwrap();
    relabelled.key_id = eomap_verify::key_id(&key);
    assert_eq!(
        VerifiedBlob::verify(&blob, &relabelled.to_bytes(), &key).unwrap_err(),
        Error::BadSignature
    );
    assert_eq!(
        VerifiedBlob::verify(&blob, &sig[..79], &key).unwrap_err(),
        Error::SignatureTruncated
    );
    assert_eq!(
        VerifiedBlob::verify(&blob, &[sig.as_slice(), &[0]].concat(), &key).unwrap_err(),
        Error::SignatureTrailingBytes
    );
    let mut bad_magic = sig.clone();
    bad_magic[0] = b'X';
    assert_eq!(
        VerifiedBlob::verify(&blob, &bad_magic, &key).unwrap_err(),
        Error::SignatureFormat
    );
    // Not a point of the curve: y = 2 has no x (x² = (y² - 1) / (d·y² + 1) is no square mod p).
    let mut not_a_key = [0u8; 32];
    not_a_key[0] = 2;
    assert_eq!(
        VerifiedBlob::verify(&blob, &sig, &not_a_key).unwrap_err(),
        Error::BadPublicKey
    );
    // A small-order key (the identity) is refused, not trusted.
    let mut identity = [0u8; 32];
    identity[0] = 1;
    assert_eq!(
        VerifiedBlob::verify(&blob, &sig, &identity).unwrap_err(),
        Error::BadPublicKey
    );
}

#[test]
fn sign_and_verify_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (blob, _, _) = shipped();
    let blob_path = d.join("b.bin");
    std::fs::write(&blob_path, &blob).unwrap();
    let (test_key, test_pub) = test_key_paths();

    // keygen: the secret owner-only and never printed, the pair never replaced.
    let out = eomap().args(["keygen", "--out"]).arg(d.join("k")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let secret = std::fs::read(d.join("k/eomap-signing.key")).unwrap();
    let said = String::from_utf8_lossy(&out.stdout).to_string();
    let hex: String = secret.iter().map(|b| format!("{b:02x}")).collect();
    assert!(!said.contains(&hex), "the secret key was printed: {said}");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(d.join("k/eomap-signing.key"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600, "{mode:o}");
    }
    let again = eomap().args(["keygen", "--out"]).arg(d.join("k")).output().unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert_eq!(
        std::fs::read(d.join("k/eomap-signing.key")).unwrap(),
        secret,
        "a key is never replaced"
    );

    // sign with the test key, verify under its public key: exit 0.
    let signed = eomap()
        .args(["sign", "--blob"])
        .arg(&blob_path)
        .arg("--key")
        .arg(&test_key)
        .output()
        .unwrap();
    assert!(signed.status.success(), "{}", String::from_utf8_lossy(&signed.stderr));
    let verify = |blob: &Path, public: &Path| {
        eomap()
            .args(["verify", "--blob"])
            .arg(blob)
            .arg("--pub")
            .arg(public)
            .output()
            .unwrap()
    };
    assert_eq!(verify(&blob_path, &test_pub).status.code(), Some(0));
    // Under the new key: refused by name, exit 1.
    let refused = verify(&blob_path, &d.join("k/eomap-signing.pub"));
    assert_eq!(refused.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&refused.stdout).contains("WrongKey"));
    // Tampered after signing (its own signature kept beside it): exit 1, BadSignature.
    let t = d.join("t.bin");
    std::fs::write(&t, tampered(&blob)).unwrap();
    std::fs::copy(signature_path(&blob_path), signature_path(&t)).unwrap();
    let refused = verify(&t, &test_pub);
    assert_eq!(refused.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&refused.stdout).contains("BadSignature"));
    // A file the kernel refuses is not signed, and no signature is left.
    let junk = d.join("junk.bin");
    std::fs::write(&junk, b"not a blob").unwrap();
    let out = eomap()
        .args(["sign", "--blob"])
        .arg(&junk)
        .arg("--key")
        .arg(&test_key)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(!signature_path(&junk).exists());
}

#[test]
fn quantize_signs_what_it_writes() {
    let dir = tempfile::tempdir().unwrap();
    let calib = dir.path().join("calib");
    common::simulate(&calib, 5, 1);
    let out = dir.path().join("q.bin");
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/eomap-f32.safetensors");
    let (key, public) = test_key_paths();
    let o = eomap()
        .args(["quantize", "--limit", "8", "--weights"])
        .arg(&weights)
        .arg("--calib")
        .arg(&calib)
        .arg("--out")
        .arg(&out)
        .arg("--sign")
        .arg(&key)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let blob = std::fs::read(&out).unwrap();
    let sig = std::fs::read(signature_path(&out)).unwrap();
    let public = eomap_tools::signing::read_public_key(&public).unwrap();
    eomap_verify::VerifiedBlob::verify(&blob, &sig, &public).expect("quantize --sign signs the blob it writes");
}
