//! # eomap-ffi: the eomap kernel from C
//!
//! A small C API over the `no_std` kernel, in the conventions C firmware
//! expects (those of TFLite Micro and CMSIS-NN): the caller owns every byte
//! of storage, sized by constants in `include/eomap.h`; every function
//! returns an [`eomap_status`], one value per kernel error plus the ones a C
//! boundary adds (a null pointer, a short or misaligned buffer, storage that
//! was never initialized); there is no global state, no heap, and no panic.
//!
//! ```c
//! static eomap_model model;
//! static eomap_scene scene;
//! static eomap_raster raster;
//! static eomap_eom eom;
//! static uint8_t workspace[EOMAP_WORKSPACE_BYTES] __attribute__((aligned(EOMAP_WORKSPACE_ALIGN)));
//!
//! int32_t layer;
//! if (eomap_model_init(blob, blob_len, &model, &layer) != EOMAP_STATUS_OK) { /* refuse the blob */ }
//! eomap_scene_init(&scene, 4.6f, 1.9f);
//! eomap_scene_set_ego(&scene, &ego_track);            /* plain structs, fixed capacity */
//! eomap_scene_push_agent(&scene, &other_track);
//! eomap_raster_draw(&raster, &scene);
//! eomap_predict(&model, &raster, workspace, sizeof workspace, &eom);
//! eomap_verdict v;
//! eomap_first_conflict(&eom, trajectory, 30, 4.6f, 1.9f, 2, &v);
//! ```
//!
//! Every `eomap_scene_*` call checks what it adds (numbers finite, shapes
//! with length or area, classes known, capacities) and adds nothing on an
//! error, so one bad track never spoils the scene. The model borrows the blob: keep it where it is (flash) for as long as
//! the model is used. Storage types hold a tag written by their `_init`
//! function, so storage that was never initialized is refused
//! (`EOMAP_STATUS_NOT_INITIALIZED`) rather than read.
//!
//! This is the only crate besides the kernel's `ops::mac` with `unsafe`:
//! turning C pointers into Rust references. Every such block checks the
//! pointer for null, the alignment and the length first, and says why the
//! rest holds in a `// SAFETY:` comment.
#![cfg_attr(target_os = "none", no_std)]
#![allow(non_camel_case_types)]
#![warn(missing_docs)]

use core::ffi::{c_char, c_void};
use core::mem::{align_of, size_of};
use eomap::geometry::{Point, CELLS, HISTORY_LEN};
use eomap::scene::{wire::Scenes, AgentClass, Lane, Polygon, Pose, Track};
use eomap::{Eom, Error, Model, Raster, Scene, Verdict, Weights, Workspace};

/// Status of every call: `EOMAP_STATUS_OK`, or what was wrong.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum eomap_status {
    /// Done.
    Ok = 0,
    /// A pointer argument is null.
    NullPointer = 1,
    /// A buffer is shorter than its constant in this header says it must be.
    BufferTooSmall = 2,
    /// A buffer is not aligned as its constant in this header says.
    Misaligned = 3,
    /// Storage passed in was never initialized by its `_init` function.
    NotInitialized = 4,
    /// A coordinate, size or heading is NaN or infinite.
    NonFinite = 10,
    /// A box with no area, a polygon with fewer than three corners or no area, a lane with no length.
    DegenerateShape = 11,
    /// A list would exceed its capacity (`EOMAP_MAX_*`).
    Capacity = 12,
    /// A track holds no step, or the ego lacks part of its history.
    ShortHistory = 13,
    /// A tensor or parameter has the wrong shape; an index is out of range.
    Shape = 14,
    /// The blob (or scene container) ends before its header says it does.
    Truncated = 20,
    /// The blob does not start with `EOMQ` (a scene container with `EOMS`).
    BadMagic = 21,
    /// The blob's format version is not the one this kernel reads.
    UnsupportedVersion = 22,
    /// The blob has bytes past the length its header gives.
    TrailingBytes = 23,
    /// The blob's CRC-32 does not match its contents.
    Checksum = 24,
    /// The blob was made for another network architecture.
    ArchitectureMismatch = 25,
    /// The blob's activations are not 8 to 16 bits wide.
    BadActivationBits = 26,
    /// A layer record disagrees with the architecture spec.
    BadLayer = 30,
    /// A zero point is out of range or disagrees with its input.
    BadZeroPoint = 31,
    /// A multiplier or shift is out of range.
    BadRequantization = 32,
    /// A weight is outside [-127, 127].
    BadWeight = 33,
    /// A look-up table holds a value out of range.
    BadTable = 34,
    /// A layer's worst-case accumulation does not fit 32 bits.
    AccumulatorRange = 35,
    /// An op's parameters could overflow its arithmetic.
    Overflow = 36,
    /// An op's input activation lies outside its width.
    ActivationRange = 37,
    /// A decision parameter of the distributional head (trade-off, tie margin, floor) is out of range, or the head has none.
    BadTradeoff = 38,
    /// The signature is shorter than `EOMAP_SIGNATURE_BYTES` (or longer).
    SignatureTruncated = 40,
    /// Not an eomap signature (magic `EOSG`, version 1).
    SignatureFormat = 41,
    /// The public key is not a valid Ed25519 key.
    BadPublicKey = 42,
    /// The blob was signed by another key than the one given.
    WrongKey = 43,
    /// The signature does not hold for the blob: it was changed after it was signed.
    BadSignature = 44,
}

impl From<Error> for eomap_status {
    fn from(e: Error) -> Self {
        match e {
            Error::NonFinite => Self::NonFinite,
            Error::DegenerateShape => Self::DegenerateShape,
            Error::Capacity => Self::Capacity,
            Error::ShortHistory => Self::ShortHistory,
            Error::Shape => Self::Shape,
            Error::Truncated => Self::Truncated,
            Error::BadMagic => Self::BadMagic,
            Error::UnsupportedVersion(_) => Self::UnsupportedVersion,
            Error::TrailingBytes => Self::TrailingBytes,
            Error::Checksum => Self::Checksum,
            Error::ArchitectureMismatch => Self::ArchitectureMismatch,
            Error::BadLayer { .. } => Self::BadLayer,
            Error::BadZeroPoint { .. } => Self::BadZeroPoint,
            Error::BadRequantization { .. } => Self::BadRequantization,
            Error::BadWeight { .. } => Self::BadWeight,
            Error::BadTable { .. } => Self::BadTable,
            Error::BadTradeoff { .. } => Self::BadTradeoff,
            Error::AccumulatorRange { .. } => Self::AccumulatorRange,
            Error::Overflow => Self::Overflow,
            Error::BadActivationBits(_) => Self::BadActivationBits,
            Error::ActivationRange => Self::ActivationRange,
        }
    }
}

/// The layer an error names, if any.
fn error_layer(e: Error) -> Option<u8> {
    match e {
        Error::BadLayer { layer }
        | Error::BadZeroPoint { layer }
        | Error::BadRequantization { layer }
        | Error::BadWeight { layer }
        | Error::BadTable { layer }
        | Error::BadTradeoff { layer }
        | Error::AccumulatorRange { layer, .. } => Some(layer),
        _ => None,
    }
}

/// Bytes of the workspace inference needs (`eomap::Workspace`).
pub const EOMAP_WORKSPACE_BYTES: usize = 132_608;
/// Alignment of the workspace, in bytes.
pub const EOMAP_WORKSPACE_ALIGN: usize = 4;
/// Bytes of a raster: 8 channels of 64 x 64 int8, channel-major.
pub const EOMAP_RASTER_BYTES: usize = 32_768;
/// Cells of the map: 64 x 64, row-major, row 0 at the far front edge.
pub const EOMAP_CELLS: usize = 4_096;
/// Poses of a track: the present and 2 s of history at 0.1 s.
pub const EOMAP_HISTORY_LEN: usize = 21;
/// Most agents a scene holds.
pub const EOMAP_MAX_AGENTS: usize = 64;
/// Most lanes a scene holds.
pub const EOMAP_MAX_LANES: usize = 96;
/// Most points of one lane's centre line.
pub const EOMAP_MAX_LANE_POINTS: usize = 24;
/// Most crosswalks a scene holds.
pub const EOMAP_MAX_CROSSWALKS: usize = 16;
/// Most drivable polygons a scene holds.
pub const EOMAP_MAX_DRIVABLE: usize = 16;
/// Most corners of one polygon.
pub const EOMAP_MAX_POLYGON_POINTS: usize = 16;
/// Bytes of a blob's signature file (`eomap sign`), what `eomap_model_init_signed` takes.
pub const EOMAP_SIGNATURE_BYTES: usize = 80;
/// Bytes of an Ed25519 public key.
pub const EOMAP_PUBLIC_KEY_BYTES: usize = 32;
/// 64-bit words of a model's storage (the parsed blob's layer table), on any target.
pub const EOMAP_MODEL_WORDS: usize = 384;
/// 64-bit words of a scene's storage, on any target.
pub const EOMAP_SCENE_WORDS: usize = 6_144;

// The header's literals are the kernel's sizes, checked on every target this builds for.
const _: () = {
    assert!(EOMAP_WORKSPACE_BYTES == size_of::<Workspace>());
    assert!(EOMAP_WORKSPACE_ALIGN == align_of::<Workspace>());
    assert!(EOMAP_RASTER_BYTES == size_of::<Raster>());
    assert!(EOMAP_CELLS == CELLS && EOMAP_CELLS == size_of::<Eom>());
    assert!(EOMAP_HISTORY_LEN == HISTORY_LEN);
    assert!(EOMAP_MAX_AGENTS == eomap::scene::MAX_AGENTS);
    assert!(EOMAP_MAX_LANES == eomap::scene::MAX_LANES);
    assert!(EOMAP_MAX_LANE_POINTS == eomap::scene::MAX_LANE_POINTS);
    assert!(EOMAP_MAX_CROSSWALKS == eomap::scene::MAX_CROSSWALKS);
    assert!(EOMAP_MAX_DRIVABLE == eomap::scene::MAX_DRIVABLE);
    assert!(EOMAP_MAX_POLYGON_POINTS == eomap::scene::MAX_POLYGON_POINTS);
    assert!(size_of::<Model<'static>>() < 8 * EOMAP_MODEL_WORDS && align_of::<Model<'static>>() <= 8);
    assert!(size_of::<Scene>() < 8 * EOMAP_SCENE_WORDS && align_of::<Scene>() <= 8);
};
#[cfg(feature = "verify")]
const _: () = {
    assert!(EOMAP_SIGNATURE_BYTES == eomap_verify::SIGNATURE_FILE_BYTES);
    assert!(EOMAP_PUBLIC_KEY_BYTES == eomap_verify::PUBLIC_KEY_BYTES);
};

#[cfg(feature = "verify")]
impl From<eomap_verify::Error> for eomap_status {
    fn from(e: eomap_verify::Error) -> Self {
        use eomap_verify::Error as V;
        match e {
            V::SignatureTruncated | V::SignatureTrailingBytes => Self::SignatureTruncated,
            V::SignatureFormat => Self::SignatureFormat,
            V::BadPublicKey => Self::BadPublicKey,
            V::WrongKey => Self::WrongKey,
            _ => Self::BadSignature,
        }
    }
}

/// Tags written by the `_init` functions into the first word of their storage.
const MODEL_TAG: u64 = 0x454F_4D41_504D_4F44; // "EOMAPMOD"
const SCENE_TAG: u64 = 0x454F_4D41_5053_434E; // "EOMAPSCN"

/// Storage of a model: a checked blob's layer table. Fill it with
/// [`eomap_model_init`]; it borrows the blob.
#[repr(C)]
pub struct eomap_model {
    /// Opaque: written and read only by this library.
    pub words: [u64; EOMAP_MODEL_WORDS],
}

/// Storage of a scene: lanes, polygons and tracks in the ego frame. Fill it
/// with [`eomap_scene_init`] and the `eomap_scene_*` functions.
#[repr(C)]
pub struct eomap_scene {
    /// Opaque: written and read only by this library.
    pub words: [u64; EOMAP_SCENE_WORDS],
}

/// The network input, `[8][64][64]` int8 channel-major, as [`eomap_raster_draw`] writes it.
#[repr(C)]
pub struct eomap_raster {
    /// The values.
    pub values: [i8; EOMAP_RASTER_BYTES],
}

/// The earliest occupancy map: per cell, the earliest step (1/8-step
/// resolution, `U5F3` bits, 0..=240) at which a vehicle may be there; 240
/// (30 steps, 3 s) means free for the whole horizon, 0 occupied now.
#[repr(C)]
pub struct eomap_eom {
    /// The cells' bits, row-major.
    pub bits: [u8; EOMAP_CELLS],
}

/// A point in the ego frame, metres (x forward, y left).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct eomap_point {
    /// Forward, metres.
    pub x: f32,
    /// Left, metres.
    pub y: f32,
}

/// A pose in the ego frame of now.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct eomap_pose {
    /// Forward, metres.
    pub x: f32,
    /// Left, metres.
    pub y: f32,
    /// Radians, 0 = the ego's heading, counter-clockwise.
    pub heading: f32,
    /// 1 if observed at this step, 0 if not (the pose is then ignored).
    pub observed: u8,
}

/// A tracked road user: its box and up to [`EOMAP_HISTORY_LEN`] poses at
/// 0.1 s, oldest first, the last one the present.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct eomap_track {
    /// 0 vehicle, 1 pedestrian, 2 cyclist.
    pub agent_class: u8,
    /// Box length, metres.
    pub length: f32,
    /// Box width, metres.
    pub width: f32,
    /// Poses used, at most [`EOMAP_HISTORY_LEN`].
    pub steps: u8,
    /// The poses, oldest first.
    pub poses: [eomap_pose; EOMAP_HISTORY_LEN],
}

/// The planner's answer.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct eomap_verdict {
    /// 1 if the trajectory may meet a vehicle, 0 if it is clear.
    pub conflict: u8,
    /// The first step that may conflict.
    pub step: u8,
    /// Its first conflicting cell: row, 0 at the far front edge.
    pub row: u8,
    /// Column, 0 at the left edge.
    pub col: u8,
    /// That cell's earliest occupancy, `U5F3` bits.
    pub earliest_bits: u8,
}

/// Null or misaligned for a `T`: the statuses every pointer argument gets first.
fn check_pointer<T>(ptr: *const T) -> Result<(), eomap_status> {
    if ptr.is_null() {
        Err(eomap_status::NullPointer)
    } else if !(ptr as usize).is_multiple_of(align_of::<T>()) {
        Err(eomap_status::Misaligned)
    } else {
        Ok(())
    }
}

/// A shared reference from a C pointer, or the status that says why not.
///
/// # Safety
/// `ptr`, if not null and aligned, points to a live `T` not written by anyone during the call.
unsafe fn from_ptr<'a, T>(ptr: *const T) -> Result<&'a T, eomap_status> {
    check_pointer(ptr)?;
    // SAFETY: not null, aligned; the caller guarantees a live `T`.
    Ok(unsafe { &*ptr })
}

/// A unique reference from a C pointer, or the status that says why not.
///
/// # Safety
/// `ptr`, if not null and aligned, points to a live `T` nobody else uses during the call.
unsafe fn from_mut<'a, T>(ptr: *mut T) -> Result<&'a mut T, eomap_status> {
    check_pointer(ptr)?;
    // SAFETY: not null, aligned; the caller guarantees a live, unshared `T`.
    Ok(unsafe { &mut *ptr })
}

/// A slice from a C pointer and count (a null pointer with count 0 is the empty slice).
///
/// # Safety
/// `ptr`, if not null, points to `len` live `T`s.
unsafe fn slice<'a, T>(ptr: *const T, len: usize) -> Result<&'a [T], eomap_status> {
    if len == 0 {
        return Ok(&[]);
    }
    check_pointer(ptr)?;
    // SAFETY: not null, aligned; the caller guarantees `len` live `T`s.
    Ok(unsafe { core::slice::from_raw_parts(ptr, len) })
}

fn status(result: Result<(), eomap_status>) -> eomap_status {
    match result {
        Ok(()) => eomap_status::Ok,
        Err(s) => s,
    }
}

/// The model stored after the tag word, if the tag says it was initialized.
fn model_of(storage: &eomap_model) -> Result<&Model<'static>, eomap_status> {
    if storage.words[0] != MODEL_TAG {
        return Err(eomap_status::NotInitialized);
    }
    let ptr = storage.words.as_ptr().wrapping_add(1) as *const Model<'static>;
    // SAFETY: the tag is written only by `eomap_model_init`, after it wrote a
    // `Model` at this address (inside the storage: size checked at compile
    // time; aligned: the words are 8-aligned, the model needs at most 8).
    Ok(unsafe { &*ptr })
}

/// Replaces the model in initialized `storage` by one over its weights as
/// `change` returns them (a decision parameter moved: the same blob); the
/// model is unchanged when `change` refuses.
fn change_weights(
    storage: &mut eomap_model,
    change: impl FnOnce(Weights<'static>) -> Result<Weights<'static>, Error>,
) -> Result<(), eomap_status> {
    let moved = Model::new(change(*model_of(storage)?.weights())?);
    let ptr = storage.words.as_mut_ptr().wrapping_add(1) as *mut Model<'static>;
    // SAFETY: the tag says a `Model` lives here (`model_of` checked it);
    // the new one borrows the same blob, so `'static` means the same as before.
    unsafe { ptr.write(moved) };
    Ok(())
}

fn scene_of(storage: &eomap_scene) -> Result<&Scene, eomap_status> {
    if storage.words[0] != SCENE_TAG {
        return Err(eomap_status::NotInitialized);
    }
    let ptr = storage.words.as_ptr().wrapping_add(1) as *const Scene;
    // SAFETY: as in `model_of`: the tag follows a `Scene` written by `eomap_scene_init`.
    Ok(unsafe { &*ptr })
}

fn scene_of_mut(storage: &mut eomap_scene) -> Result<&mut Scene, eomap_status> {
    if storage.words[0] != SCENE_TAG {
        return Err(eomap_status::NotInitialized);
    }
    let ptr = storage.words.as_mut_ptr().wrapping_add(1) as *mut Scene;
    // SAFETY: as in `scene_of`, and the storage is borrowed uniquely.
    Ok(unsafe { &mut *ptr })
}

/// Checks a blob (framing, checksum, architecture, every layer's ranges)
/// and stores the model in `model`. On a layer's error `*layer` (if not
/// null) receives the layer's index, else -1.
///
/// # Safety
/// `blob` points to `blob_len` bytes that stay unchanged, at the same
/// address, for as long as `model` is used; `model` points to writable
/// storage of an `eomap_model`; `layer` is null or points to an `int32_t`.
#[no_mangle]
pub unsafe extern "C" fn eomap_model_init(
    blob: *const u8,
    blob_len: usize,
    model: *mut eomap_model,
    layer: *mut i32,
) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let (bytes, storage) = unsafe { (slice(blob, blob_len)?, from_mut(model)?) };
        storage.words[0] = 0;
        let parsed = Weights::parse(bytes);
        if !layer.is_null() {
            let at = parsed.err().and_then(error_layer).map_or(-1, i32::from);
            // SAFETY: not null; the caller guarantees it points to an `int32_t`.
            unsafe { layer.write_unaligned(at) };
        }
        let model_value = Model::new(parsed?);
        let ptr = storage.words.as_mut_ptr().wrapping_add(1) as *mut Model<'static>;
        // SAFETY: inside the storage and aligned (compile-time checks above);
        // the blob outlives the model by the caller's contract, so `'static`
        // stands for "as long as the model is used".
        unsafe { ptr.write(core::mem::transmute::<Model<'_>, Model<'static>>(model_value)) };
        storage.words[0] = MODEL_TAG;
        Ok(())
    })())
}

/// Checks the signature file `sig` (`sig_len` bytes, `EOMAP_SIGNATURE_BYTES`
/// of `eomap sign`) over every byte of the blob against the Ed25519
/// `public_key` (`EOMAP_PUBLIC_KEY_BYTES`) the firmware holds, before
/// anything of the blob is parsed; then does what `eomap_model_init` does.
/// A short signature, another signer's key, a blob changed after signing
/// each have their own status, and `model` is left uninitialized.
/// Needs the library built with its `verify` feature.
///
/// # Safety
/// As `eomap_model_init`; `sig` points to `sig_len` readable bytes and
/// `public_key` to `EOMAP_PUBLIC_KEY_BYTES`.
#[cfg(feature = "verify")]
#[no_mangle]
pub unsafe extern "C" fn eomap_model_init_signed(
    blob: *const u8,
    blob_len: usize,
    sig: *const u8,
    sig_len: usize,
    public_key: *const u8,
    model: *mut eomap_model,
    layer: *mut i32,
) -> eomap_status {
    let checked = (|| {
        // SAFETY: per the contract above.
        let (bytes, signature, key) = unsafe {
            (
                slice(blob, blob_len)?,
                slice(sig, sig_len)?,
                slice(public_key, EOMAP_PUBLIC_KEY_BYTES)?,
            )
        };
        let key: &[u8; EOMAP_PUBLIC_KEY_BYTES] = key.try_into().map_err(|_| eomap_status::BadPublicKey)?;
        eomap_verify::VerifiedBlob::verify(bytes, signature, key)?;
        Ok(())
    })();
    if let Err(e) = checked {
        // SAFETY: `model` is null or points to writable `eomap_model` storage (the contract).
        if let Some(storage) = unsafe { model.as_mut() } {
            storage.words[0] = 0;
        }
        if !layer.is_null() {
            // SAFETY: not null; the caller guarantees it points to an `int32_t`.
            unsafe { layer.write_unaligned(-1) };
        }
        return e;
    }
    // SAFETY: per the contract above; the bytes are the ones just verified.
    unsafe { eomap_model_init(blob, blob_len, model, layer) }
}

/// The trade-off `λ` of a model with the distributional head, in `Q24`
/// (`λ · 2^24`), into `*lambda_q24`. `EOMAP_STATUS_BAD_TRADEOFF` for a model
/// with the map head, which has none.
///
/// # Safety
/// `model` points to an initialized `eomap_model`; `lambda_q24` to an `int32_t`.
#[no_mangle]
pub unsafe extern "C" fn eomap_model_tradeoff(model: *const eomap_model, lambda_q24: *mut i32) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let (storage, out) = unsafe { (from_ptr(model)?, from_mut(lambda_q24)?) };
        let weights = model_of(storage)?.weights();
        *out = weights.tradeoff().ok_or(Error::BadTradeoff {
            layer: eomap::arch::HEAD_LAYER as u8,
        })?;
        Ok(())
    })())
}

/// Moves a model with the distributional head to the trade-off `λ =
/// lambda_q24 / 2^24` (1 to 2^24): larger is later and less aggressive. The
/// same blob serves every operating point; nothing is re-checked.
/// `EOMAP_STATUS_BAD_TRADEOFF` (the model unchanged) for a value out of
/// range or a model with the map head.
///
/// # Safety
/// `model` points to an initialized `eomap_model`, not in use by another call.
#[no_mangle]
pub unsafe extern "C" fn eomap_model_set_tradeoff(model: *mut eomap_model, lambda_q24: i32) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let storage = unsafe { from_mut(model)? };
        change_weights(storage, |w| w.with_tradeoff(lambda_q24))
    })())
}

/// The tie margin of a model with the distributional head, both parts in
/// `Q24`, into `*base_q24` and `*per_step_q24`: the map is the earliest step
/// whose expected cost is within `base + per_step · (steps earlier)` of the
/// lowest. `EOMAP_STATUS_BAD_TRADEOFF` for a model with the map head.
///
/// # Safety
/// `model` points to an initialized `eomap_model`; `base_q24` and
/// `per_step_q24` to an `int32_t` each.
#[no_mangle]
pub unsafe extern "C" fn eomap_model_tie_margin(
    model: *const eomap_model,
    base_q24: *mut i32,
    per_step_q24: *mut i32,
) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let (storage, base, per_step) = unsafe { (from_ptr(model)?, from_mut(base_q24)?, from_mut(per_step_q24)?) };
        let margin = model_of(storage)?.weights().tie_margin().ok_or(Error::BadTradeoff {
            layer: eomap::arch::HEAD_LAYER as u8,
        })?;
        (*base, *per_step) = (margin.base, margin.per_step);
        Ok(())
    })())
}

/// Sets the tie margin of a model with the distributional head, each part
/// 0 to 2^24 (`Q24`): wider leans near ties earlier, never later; 0 and 0
/// is the decision without a margin. `EOMAP_STATUS_BAD_TRADEOFF` (the model
/// unchanged) for a part out of range or a model with the map head.
///
/// # Safety
/// `model` points to an initialized `eomap_model`, not in use by another call.
#[no_mangle]
pub unsafe extern "C" fn eomap_model_set_tie_margin(
    model: *mut eomap_model,
    base_q24: i32,
    per_step_q24: i32,
) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let storage = unsafe { from_mut(model)? };
        let margin = eomap::ops::cdf_head::TieMargin {
            base: base_q24,
            per_step: per_step_q24,
        };
        change_weights(storage, |w| w.with_tie_margin(margin))
    })())
}

/// The physics floor of a model with the distributional head into
/// `*steps`: the map is never later than the prior channel's step moved
/// that many steps earlier; -1 for none. By how many cells the prior is
/// dilated first: `eomap_model_floor_dilation`. `EOMAP_STATUS_BAD_TRADEOFF`
/// for a model with the map head.
///
/// # Safety
/// `model` points to an initialized `eomap_model`; `steps` to an `int32_t`.
#[no_mangle]
pub unsafe extern "C" fn eomap_model_floor(model: *const eomap_model, steps: *mut i32) -> eomap_status {
    // SAFETY: per the contract above.
    unsafe { read_floor(model, steps, |f| f.map_or(-1, |f| i32::from(f.steps))) }
}

/// By how many cells the physics floor of a model with the distributional
/// head dilates the prior first (each pass, a cell capped by its drivable
/// 3x3 neighbours' steps too) into `*cells`: 0 for a plain floor or none.
/// `EOMAP_STATUS_BAD_TRADEOFF` for a model with the map head.
///
/// # Safety
/// `model` points to an initialized `eomap_model`; `cells` to an `int32_t`.
#[no_mangle]
pub unsafe extern "C" fn eomap_model_floor_dilation(model: *const eomap_model, cells: *mut i32) -> eomap_status {
    // SAFETY: per the contract above.
    unsafe { read_floor(model, cells, |f| f.map_or(0, |f| i32::from(f.dilation))) }
}

/// Both floor getters: `*out = read(the floor)`, `EOMAP_STATUS_BAD_TRADEOFF`
/// for a model with the map head.
///
/// # Safety
/// As theirs.
unsafe fn read_floor(
    model: *const eomap_model,
    out: *mut i32,
    read: impl FnOnce(Option<eomap::ops::floor::Floor>) -> i32,
) -> eomap_status {
    status((|| {
        // SAFETY: per the callers' contract.
        let (storage, out) = unsafe { (from_ptr(model)?, from_mut(out)?) };
        let weights = model_of(storage)?.weights();
        if weights.head() != eomap::arch::HeadKind::Distribution {
            return Err(Error::BadTradeoff {
                layer: eomap::arch::HEAD_LAYER as u8,
            }
            .into());
        }
        *out = read(weights.floor());
        Ok(())
    })())
}

/// Sets the physics floor of a model with the distributional head: `steps`
/// 0 to 30 (the map never later than the prior's step moved that much
/// earlier), or -1 for none. `EOMAP_STATUS_BAD_TRADEOFF` (the model
/// unchanged) for any other value or a model with the map head.
///
/// # Safety
/// `model` points to an initialized `eomap_model`, not in use by another call.
#[no_mangle]
pub unsafe extern "C" fn eomap_model_set_floor(model: *mut eomap_model, steps: i32) -> eomap_status {
    // SAFETY: per the contract above.
    unsafe { set_floor(model, steps, 0) }
}

/// `eomap_model_set_floor` with the prior dilated by `cells` (0 to 2)
/// first: each pass, each cell is also capped by the steps of its 3x3
/// drivable neighbours. `EOMAP_STATUS_BAD_TRADEOFF` (the model unchanged)
/// for `cells` out of range too.
///
/// # Safety
/// `model` points to an initialized `eomap_model`, not in use by another call.
#[no_mangle]
pub unsafe extern "C" fn eomap_model_set_dilated_floor(
    model: *mut eomap_model,
    steps: i32,
    cells: i32,
) -> eomap_status {
    // SAFETY: per the contract above.
    unsafe { set_floor(model, steps, cells) }
}

/// Both floor setters: `steps` -1 for none.
///
/// # Safety
/// As theirs.
unsafe fn set_floor(model: *mut eomap_model, steps: i32, dilation: i32) -> eomap_status {
    status((|| {
        // SAFETY: per the callers' contract.
        let storage = unsafe { from_mut(model)? };
        let bad = Error::BadTradeoff {
            layer: eomap::arch::HEAD_LAYER as u8,
        };
        let floor = match steps {
            -1 => None,
            s => Some(eomap::ops::floor::Floor {
                steps: u8::try_from(s).map_err(|_| bad)?,
                dilation: u8::try_from(dilation).map_err(|_| bad)?,
            }),
        };
        change_weights(storage, |w| w.with_floor(floor))
    })())
}

/// Empties `scene` around an ego box of `ego_length` x `ego_width` metres.
///
/// # Safety
/// `scene` points to writable storage of an `eomap_scene`.
#[no_mangle]
pub unsafe extern "C" fn eomap_scene_init(scene: *mut eomap_scene, ego_length: f32, ego_width: f32) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let storage = unsafe { from_mut(scene)? };
        if !(ego_length.is_finite() && ego_width.is_finite()) {
            return Err(eomap_status::NonFinite);
        }
        init_scene(storage, ego_length, ego_width);
        Ok(())
    })())
}

/// Writes an empty scene into `storage` and tags it.
fn init_scene(storage: &mut eomap_scene, ego_length: f32, ego_width: f32) {
    let ptr = storage.words.as_mut_ptr().wrapping_add(1) as *mut Scene;
    // SAFETY: inside the storage and aligned (compile-time checks above).
    unsafe { ptr.write(Scene::new(ego_length, ego_width)) };
    storage.words[0] = SCENE_TAG;
}

/// A C track as a kernel track: the class checked, the poses oldest first.
fn track_of(t: &eomap_track) -> Result<Track, eomap_status> {
    let class = match t.agent_class {
        0 => AgentClass::Vehicle,
        1 => AgentClass::Pedestrian,
        2 => AgentClass::Cyclist,
        _ => return Err(eomap_status::Shape),
    };
    let steps = t.steps as usize;
    let poses = t.poses.get(..steps).ok_or(eomap_status::Capacity)?;
    let mut track = Track::new(class, t.length, t.width);
    for p in poses {
        track.push((p.observed != 0).then(|| Pose::new(p.x, p.y, p.heading)));
    }
    Ok(track)
}

fn points_of(points: &[eomap_point], capacity: usize) -> Result<heapless::Vec<Point, 24>, eomap_status> {
    if points.len() > capacity {
        return Err(eomap_status::Capacity);
    }
    points
        .iter()
        .map(|p| Point::new(p.x, p.y))
        .try_fold(heapless::Vec::new(), |mut v, p| {
            v.push(p).map_err(|_| eomap_status::Capacity)?;
            Ok(v)
        })
}

/// Sets the ego's track: its box and its history (the last pose is the
/// frame origin, so it should be `(0, 0, 0)`).
///
/// # Safety
/// `scene` points to an initialized `eomap_scene`; `track` to an `eomap_track`.
#[no_mangle]
pub unsafe extern "C" fn eomap_scene_set_ego(scene: *mut eomap_scene, track: *const eomap_track) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let (storage, t) = unsafe { (from_mut(scene)?, from_ptr(track)?) };
        let ego = track_of(t)?;
        ego.validate()?;
        scene_of_mut(storage)?.ego = ego;
        Ok(())
    })())
}

/// Adds a road user.
///
/// # Safety
/// `scene` points to an initialized `eomap_scene`; `track` to an `eomap_track`.
#[no_mangle]
pub unsafe extern "C" fn eomap_scene_push_agent(scene: *mut eomap_scene, track: *const eomap_track) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let (storage, t) = unsafe { (from_mut(scene)?, from_ptr(track)?) };
        let agent = track_of(t)?;
        agent.validate()?;
        scene_of_mut(storage)?.push_agent(agent).map_err(Into::into)
    })())
}

/// Adds a lane: its centre line (`count` points, in the direction of travel) and width.
///
/// # Safety
/// `scene` points to an initialized `eomap_scene`; `points` to `count` `eomap_point`s.
#[no_mangle]
pub unsafe extern "C" fn eomap_scene_push_lane(
    scene: *mut eomap_scene,
    points: *const eomap_point,
    count: usize,
    width: f32,
) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let (storage, points) = unsafe { (from_mut(scene)?, slice(points, count)?) };
        let points = points_of(points, EOMAP_MAX_LANE_POINTS)?;
        let lane = Lane::new(&points, width)?;
        lane.validate()?;
        scene_of_mut(storage)?.push_lane(lane).map_err(Into::into)
    })())
}

/// Where a polygon goes in a scene.
#[derive(Clone, Copy)]
enum PolygonKind {
    Crosswalk,
    Drivable,
}

/// The shared body of the two polygon pushes.
///
/// # Safety
/// As [`eomap_scene_push_crosswalk`].
unsafe fn push_polygon(
    scene: *mut eomap_scene,
    points: *const eomap_point,
    count: usize,
    kind: PolygonKind,
) -> eomap_status {
    status((|| {
        // SAFETY: per the callers' contract.
        let (storage, points) = unsafe { (from_mut(scene)?, slice(points, count)?) };
        let polygon = Polygon::new(&points_of(points, EOMAP_MAX_POLYGON_POINTS)?)?;
        polygon.validate()?;
        let scene = scene_of_mut(storage)?;
        match kind {
            PolygonKind::Crosswalk => scene.push_crosswalk(polygon),
            PolygonKind::Drivable => scene.push_drivable(polygon),
        }
        .map_err(Into::into)
    })())
}

/// Adds a crosswalk polygon (`count` corners).
///
/// # Safety
/// `scene` points to an initialized `eomap_scene`; `points` to `count` `eomap_point`s.
#[no_mangle]
pub unsafe extern "C" fn eomap_scene_push_crosswalk(
    scene: *mut eomap_scene,
    points: *const eomap_point,
    count: usize,
) -> eomap_status {
    // SAFETY: the same contract.
    unsafe { push_polygon(scene, points, count, PolygonKind::Crosswalk) }
}

/// Adds a drivable polygon beyond the lanes (`count` corners).
///
/// # Safety
/// `scene` points to an initialized `eomap_scene`; `points` to `count` `eomap_point`s.
#[no_mangle]
pub unsafe extern "C" fn eomap_scene_push_drivable(
    scene: *mut eomap_scene,
    points: *const eomap_point,
    count: usize,
) -> eomap_status {
    // SAFETY: the same contract.
    unsafe { push_polygon(scene, points, count, PolygonKind::Drivable) }
}

/// The number of scenes in a scene container (`EOMS`), checked (framing and checksum).
///
/// # Safety
/// `wire` points to `wire_len` bytes; `count` to a writable `size_t`.
#[no_mangle]
pub unsafe extern "C" fn eomap_scene_count(wire: *const u8, wire_len: usize, count: *mut usize) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let (bytes, out) = unsafe { (slice(wire, wire_len)?, from_mut(count)?) };
        *out = Scenes::parse(bytes)?.len();
        Ok(())
    })())
}

/// Scene `index` of a scene container (`EOMS`, the scene wire format that
/// `eomap firmware` bakes in) into `scene`, which need not be initialized.
///
/// # Safety
/// `wire` points to `wire_len` bytes; `scene` to writable storage of an `eomap_scene`.
#[no_mangle]
pub unsafe extern "C" fn eomap_scene_decode(
    wire: *const u8,
    wire_len: usize,
    index: usize,
    scene: *mut eomap_scene,
) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let bytes = unsafe { slice(wire, wire_len)? };
        let scenes = Scenes::parse(bytes)?;
        // SAFETY: per the contract above.
        let storage = unsafe { from_mut(scene)? };
        if storage.words[0] != SCENE_TAG {
            // The decode replaces everything, the ego's box included.
            init_scene(storage, 4.6, 1.9);
        }
        scenes.decode(index, scene_of_mut(storage)?).map_err(Into::into)
    })())
}

/// Rasterizes `scene` into `raster` (the network input).
///
/// # Safety
/// `raster` points to writable storage of an `eomap_raster`; `scene` to an initialized `eomap_scene`.
#[no_mangle]
pub unsafe extern "C" fn eomap_raster_draw(raster: *mut eomap_raster, scene: *const eomap_scene) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let (out, storage) = unsafe { (from_mut(raster)?, from_ptr(scene)?) };
        let scene = scene_of(storage)?;
        // SAFETY: `Raster` is `repr(transparent)` over the same `[i8; EOMAP_RASTER_BYTES]`
        // (sizes checked at compile time), and every byte pattern is a valid raster.
        let raster = unsafe { &mut *(out as *mut eomap_raster as *mut Raster) };
        raster.draw(scene).map_err(Into::into)
    })())
}

/// CRC-32 of a raster's bytes, the digest the firmware prints (0 for a null pointer).
///
/// # Safety
/// `raster` is null or points to an `eomap_raster`.
#[no_mangle]
pub unsafe extern "C" fn eomap_raster_digest(raster: *const eomap_raster) -> u32 {
    // SAFETY: per the contract above.
    match unsafe { from_ptr(raster) } {
        Ok(r) => eomap::crc::crc32(r.values.iter().map(|&v| v as u8)),
        Err(_) => 0,
    }
}

/// CRC-32 of a map's bits, the digest the firmware prints (0 for a null pointer).
///
/// # Safety
/// `eom` is null or points to an `eomap_eom`.
#[no_mangle]
pub unsafe extern "C" fn eomap_eom_digest(eom: *const eomap_eom) -> u32 {
    // SAFETY: per the contract above.
    match unsafe { from_ptr(eom) } {
        Ok(e) => eomap::crc::crc32(e.bits.iter().copied()),
        Err(_) => 0,
    }
}

/// One inference: the map of `raster` into `eom`, with `workspace` as
/// scratch (`EOMAP_WORKSPACE_BYTES` bytes at least, aligned to
/// `EOMAP_WORKSPACE_ALIGN`; its contents before the call do not matter).
///
/// # Safety
/// `model` points to an initialized `eomap_model` whose blob is still in
/// place; `raster` to an `eomap_raster`; `workspace` to `workspace_len`
/// writable bytes; `eom` to writable storage of an `eomap_eom`; the
/// workspace and the map overlap nothing else passed.
#[no_mangle]
pub unsafe extern "C" fn eomap_predict(
    model: *const eomap_model,
    raster: *const eomap_raster,
    workspace: *mut c_void,
    workspace_len: usize,
    eom: *mut eomap_eom,
) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let (storage, input, out) = unsafe { (from_ptr(model)?, from_ptr(raster)?, from_mut(eom)?) };
        let model = model_of(storage)?;
        if workspace.is_null() {
            return Err(eomap_status::NullPointer);
        }
        if workspace_len < EOMAP_WORKSPACE_BYTES {
            return Err(eomap_status::BufferTooSmall);
        }
        // SAFETY: the workspace is only plain integer arrays (`repr(C)`), valid for any bytes.
        let ws = unsafe { from_mut(workspace as *mut Workspace)? };
        // SAFETY: `Raster` and `Eom` are `repr(transparent)` over the same byte
        // arrays (sizes checked at compile time); any bytes are valid for both.
        let (input, out) = unsafe {
            (
                &*(input as *const eomap_raster as *const Raster),
                &mut *(out as *mut eomap_eom as *mut Eom),
            )
        };
        model.predict(input, ws, out).map_err(Into::into)
    })())
}

/// The first step at which a candidate ego trajectory (`count` poses at
/// 0.1 s, the first one now) may meet a vehicle, for an ego box of
/// `length` x `width` metres and a margin of `margin_steps` steps.
///
/// # Safety
/// `eom` points to an `eomap_eom`; `trajectory` to `count` `eomap_pose`s
/// (`observed` is ignored); `verdict` to writable storage of an `eomap_verdict`.
#[no_mangle]
pub unsafe extern "C" fn eomap_first_conflict(
    eom: *const eomap_eom,
    trajectory: *const eomap_pose,
    count: usize,
    length: f32,
    width: f32,
    margin_steps: u8,
    verdict: *mut eomap_verdict,
) -> eomap_status {
    status((|| {
        // SAFETY: per the contract above.
        let (map, poses, out) = unsafe { (from_ptr(eom)?, slice(trajectory, count)?, from_mut(verdict)?) };
        // SAFETY: `Eom` is `repr(transparent)` over the same bytes; any bytes are valid.
        let map = unsafe { &*(map as *const eomap_eom as *const Eom) };
        let mut path: heapless::Vec<Pose, { eomap::geometry::T }> = heapless::Vec::new();
        for p in poses.iter().take(eomap::geometry::T) {
            path.push(Pose::new(p.x, p.y, p.heading))
                .map_err(|_| eomap_status::Capacity)?;
        }
        *out = match map.first_conflict(&path, length, width, margin_steps)? {
            Verdict::Clear => eomap_verdict::default(),
            Verdict::Conflict { step, cell, earliest } => eomap_verdict {
                conflict: 1,
                step,
                row: cell.row,
                col: cell.col,
                earliest_bits: earliest.to_bits(),
            },
        };
        Ok(())
    })())
}

/// The name of a status value, as a static NUL-terminated string
/// (`"EOMAP_STATUS_OK"`, ...; `"EOMAP_STATUS_UNKNOWN"` for a value that is none).
/// Takes the value as an integer, so any value a C caller passes is defined.
#[no_mangle]
pub extern "C" fn eomap_status_name(status: i32) -> *const c_char {
    static NAMES: [(eomap_status, &core::ffi::CStr); 31] = [
        (eomap_status::Ok, c"EOMAP_STATUS_OK"),
        (eomap_status::NullPointer, c"EOMAP_STATUS_NULL_POINTER"),
        (eomap_status::BufferTooSmall, c"EOMAP_STATUS_BUFFER_TOO_SMALL"),
        (eomap_status::Misaligned, c"EOMAP_STATUS_MISALIGNED"),
        (eomap_status::NotInitialized, c"EOMAP_STATUS_NOT_INITIALIZED"),
        (eomap_status::NonFinite, c"EOMAP_STATUS_NON_FINITE"),
        (eomap_status::DegenerateShape, c"EOMAP_STATUS_DEGENERATE_SHAPE"),
        (eomap_status::Capacity, c"EOMAP_STATUS_CAPACITY"),
        (eomap_status::ShortHistory, c"EOMAP_STATUS_SHORT_HISTORY"),
        (eomap_status::Shape, c"EOMAP_STATUS_SHAPE"),
        (eomap_status::Truncated, c"EOMAP_STATUS_TRUNCATED"),
        (eomap_status::BadMagic, c"EOMAP_STATUS_BAD_MAGIC"),
        (eomap_status::UnsupportedVersion, c"EOMAP_STATUS_UNSUPPORTED_VERSION"),
        (eomap_status::TrailingBytes, c"EOMAP_STATUS_TRAILING_BYTES"),
        (eomap_status::Checksum, c"EOMAP_STATUS_CHECKSUM"),
        (
            eomap_status::ArchitectureMismatch,
            c"EOMAP_STATUS_ARCHITECTURE_MISMATCH",
        ),
        (eomap_status::BadLayer, c"EOMAP_STATUS_BAD_LAYER"),
        (eomap_status::BadZeroPoint, c"EOMAP_STATUS_BAD_ZERO_POINT"),
        (eomap_status::BadRequantization, c"EOMAP_STATUS_BAD_REQUANTIZATION"),
        (eomap_status::BadWeight, c"EOMAP_STATUS_BAD_WEIGHT"),
        (eomap_status::BadTable, c"EOMAP_STATUS_BAD_TABLE"),
        (eomap_status::AccumulatorRange, c"EOMAP_STATUS_ACCUMULATOR_RANGE"),
        (eomap_status::Overflow, c"EOMAP_STATUS_OVERFLOW"),
        (eomap_status::BadActivationBits, c"EOMAP_STATUS_BAD_ACTIVATION_BITS"),
        (eomap_status::ActivationRange, c"EOMAP_STATUS_ACTIVATION_RANGE"),
        (eomap_status::BadTradeoff, c"EOMAP_STATUS_BAD_TRADEOFF"),
        (eomap_status::SignatureTruncated, c"EOMAP_STATUS_SIGNATURE_TRUNCATED"),
        (eomap_status::SignatureFormat, c"EOMAP_STATUS_SIGNATURE_FORMAT"),
        (eomap_status::BadPublicKey, c"EOMAP_STATUS_BAD_PUBLIC_KEY"),
        (eomap_status::WrongKey, c"EOMAP_STATUS_WRONG_KEY"),
        (eomap_status::BadSignature, c"EOMAP_STATUS_BAD_SIGNATURE"),
    ];
    NAMES
        .iter()
        .find(|(s, _)| *s as i32 == status)
        .map_or(c"EOMAP_STATUS_UNKNOWN", |&(_, name)| name)
        .as_ptr()
}

#[cfg(all(target_os = "none", not(feature = "verify")))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    extern "C" {
        /// Deliberately undefined: a C firmware that links `-Wl,--gc-sections`
        /// fails to link while any panic path of this library is reachable.
        fn eomap_ffi_has_a_reachable_panic() -> !;
    }
    // SAFETY: never linked unless a panic path is reachable, and then the link fails.
    unsafe { eomap_ffi_has_a_reachable_panic() }
}

/// With the verifier linked in, a panic path is reachable (ed25519-dalek's
/// scalar multiplication indexes its tables with digits the optimizer
/// cannot bound), so the link-time proof is made by the build without it
/// (`eomap firmware`); here a panic stops the core at a breakpoint, before
/// any model exists (verification runs first).
#[cfg(all(target_os = "none", feature = "verify"))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {
        core::hint::spin_loop();
    }
}
