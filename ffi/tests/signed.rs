//! `eomap_model_init_signed`: the shipped blob under the test key makes a
//! model; a tampered blob, another key's signature, a short signature and a
//! bad key each get their own status, and leave the model uninitialized.

use eomap_ffi::*;
use std::mem::MaybeUninit;
use std::path::Path;

fn read(rel: &str) -> Vec<u8> {
    std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)).unwrap()
}

fn init(blob: &[u8], sig: &[u8], key: &[u8]) -> (eomap_status, i32, bool) {
    let mut model = MaybeUninit::<eomap_model>::zeroed();
    let mut layer = 7i32;
    // SAFETY: every pointer is to live memory of the stated length.
    let status = unsafe {
        eomap_model_init_signed(
            blob.as_ptr(),
            blob.len(),
            sig.as_ptr(),
            sig.len(),
            key.as_ptr(),
            model.as_mut_ptr(),
            &mut layer,
        )
    };
    let mut lambda = 0i32;
    // SAFETY: the model storage is initialized memory (zeroed or by the call).
    let usable = unsafe { eomap_model_tradeoff(model.as_ptr(), &mut lambda) } != eomap_status::NotInitialized;
    (status, layer, usable)
}

#[test]
fn only_the_signed_blob_under_its_key_makes_a_model() {
    let (blob, sig, key) = (
        read("weights/eomap-int8.bin"),
        read("weights/eomap-int8.bin.sig"),
        read("keys/test-signing.pub"),
    );
    assert_eq!(init(&blob, &sig, &key), (eomap_status::Ok, -1, true));

    let mut tampered = blob.clone();
    let at = tampered.len() / 2;
    tampered[at] ^= 1;
    let body = tampered.len() - 4;
    let crc = eomap::crc::crc32(tampered[..body].iter().copied());
    tampered[body..].copy_from_slice(&crc.to_le_bytes());
    assert_eq!(init(&tampered, &sig, &key), (eomap_status::BadSignature, -1, false));

    let mut other = key.clone();
    other[0] ^= 0x55; // another key (or none): either way not the signer's
    let (status, _, usable) = init(&blob, &sig, &other);
    assert!(
        matches!(status, eomap_status::WrongKey | eomap_status::BadPublicKey),
        "{status:?}"
    );
    assert!(!usable);
    assert_eq!(
        init(&blob, &sig[..EOMAP_SIGNATURE_BYTES - 1], &key).0,
        eomap_status::SignatureTruncated
    );
    let mut format = sig.clone();
    format[4] = 9;
    assert_eq!(init(&blob, &format, &key).0, eomap_status::SignatureFormat);
    // The names C code prints.
    for (s, name) in [
        (eomap_status::BadSignature, "EOMAP_STATUS_BAD_SIGNATURE"),
        (eomap_status::WrongKey, "EOMAP_STATUS_WRONG_KEY"),
    ] {
        // SAFETY: the name is a static NUL-terminated string.
        let got = unsafe { std::ffi::CStr::from_ptr(eomap_status_name(s as i32)) };
        assert_eq!(got.to_str().unwrap(), name);
    }
    // SAFETY: null pointers are refused, never read.
    let status = unsafe {
        eomap_model_init_signed(
            blob.as_ptr(),
            blob.len(),
            std::ptr::null(),
            80,
            key.as_ptr(),
            std::ptr::null_mut(),
            std::ptr::null_mut(),
        )
    };
    assert_eq!(status, eomap_status::NullPointer);
}
