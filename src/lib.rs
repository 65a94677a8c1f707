//! # eomap: earliest occupancy maps on a microcontroller
//!
//! For every cell of the 50 m x 50 m critical region around a car, eomap
//! predicts the *earliest* time within the next 3 s at which any vehicle,
//! seen or not yet seen, may be there (Ren et al., "Safety-aware Motion
//! Prediction with Unseen Vehicles for Autonomous Driving", ICCV 2021). A
//! planner then throws out every candidate trajectory that could meet
//! another vehicle ([`Eom::first_conflict`]).
//!
//! This crate is the part that links into vehicle firmware: `no_std`, no
//! heap, integer arithmetic only (int8 weights, activations of 8 to 13 bits
//! held in `i16`), no `unsafe` outside the one DSP module
//! ([`ops::mac`], whose safe twin it is tested against), and every buffer sized at compile
//! time. Its modules are layered, each using only those above it in this
//! table (`ARCHITECTURE.md` draws it; `tests/layers.rs` keeps it so):
//!
//! | module | what |
//! | --- | --- |
//! | [`geometry`] | the region, the grid, time steps, poses, cell ↔ ego-frame conversions |
//! | [`crc`] | CRC-32 of blobs, scene messages and digests |
//! | [`quant`] | requantization: Q31 multipliers, gemmlowp rounding, the activations' width |
//! | [`channel`] | the input-channel contract: order and encoding of the 8 raster channels |
//! | [`coverage`] | which cells a box, a polygon or a lane covers |
//! | [`scene`] | what the car knows: lanes, polygons, tracks (bounded `heapless` lists) |
//! | [`kinematics`] | physics extrapolation of a track (the prior channel, the baselines) |
//! | [`raster`] | the rasterizer: a scene becomes the 8-channel int8 input |
//! | [`arch`] | the one architecture spec: layers, parameter and MAC counts, the memory plan |
//! | [`ops`] | the quantized ops, each with a plain reference next to the fast path |
//! | [`blob`] | the weights blob: zero-copy checked parser (and, with `std`, the writer) |
//! | [`eom`] | the output map and the planner query |
//! | [`model`] | inference in a caller-owned [`Workspace`] |
//!
//! ```
//! use eomap::{Eom, Model, Raster, Scene, Weights, Workspace, geometry::HISTORY_LEN, scene::Pose};
//! # fn main() -> Result<(), eomap::Error> {
//! // Once, at start-up: check the blob and keep the workspace in a static.
//! let model = Model::new(Weights::parse(eomap::BUNDLED_BLOB)?);
//! let mut workspace = Box::new(Workspace::new());
//!
//! // Every perception frame: the scene in the ego frame, then one inference.
//! let mut scene = Scene::new(4.6, 1.9);
//! for _ in 0..HISTORY_LEN {
//!     scene.ego.push(Some(Pose::new(0.0, 0.0, 0.0)));
//! }
//! let mut raster = Raster::new();
//! raster.draw(&scene)?;
//! let mut eom = Eom::free();
//! model.predict(&raster, &mut workspace, &mut eom)?;
//!
//! // The planner asks whether a candidate trajectory meets anything.
//! let straight: Vec<Pose> = (0..30).map(|k| Pose::new(k as f32, 0.0, 0.0)).collect();
//! let verdict = eom.first_conflict(&straight, 4.6, 1.9, 2)?;
//! # let _ = verdict;
//! # Ok(()) }
//! ```
#![no_std]
// One module, `ops::mac`, allows `unsafe` for the Cortex-M DSP multiply-accumulate.
#![deny(unsafe_code)]
#![warn(missing_docs)]

#[cfg(feature = "std")]
extern crate std;

pub mod arch;
pub mod blob;
pub mod channel;
pub mod coverage;
pub mod crc;
pub mod eom;
pub mod geometry;
pub mod kinematics;
pub mod model;
pub mod ops;
pub mod quant;
pub mod raster;
pub mod scene;

pub use blob::Weights;

/// The shipped blob (`weights/eomap-int8.bin`: int8 weights, 13-bit
/// activations, the distributional head with prior offsets at its shipped
/// trade-off and a 16,384-entry probability table, format 6), quantized
/// from the shipped float weights; see `weights/MODEL.md`.
/// Parse it with [`Weights::parse`] like any other blob, and move it along
/// its MR–aggressiveness curve with [`Weights::with_tradeoff`].
///
/// It is 4-byte aligned, as any blob should be placed for speed: the
/// Cortex-M7's multiply-accumulate then loads weight pairs with `LDRD`.
#[cfg(feature = "bundled-weights")]
pub static BUNDLED_BLOB: &[u8] = &BUNDLED.0;

#[cfg(feature = "bundled-weights")]
#[repr(C, align(4))]
struct Aligned<const N: usize>([u8; N]);

#[cfg(feature = "bundled-weights")]
static BUNDLED: Aligned<{ include_bytes!("../weights/eomap-int8.bin").len() }> =
    Aligned(*include_bytes!("../weights/eomap-int8.bin"));
pub use eom::{Eom, Verdict};
pub use model::{Decision, Model, Workspace};
pub use raster::Raster;
pub use scene::Scene;

/// Everything that can go wrong, each case distinct so callers can react.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Error {
    /// A coordinate, size or heading is NaN or infinite.
    NonFinite,
    /// A box with no area, a polygon with fewer than three corners or no area, a lane with no length.
    DegenerateShape,
    /// A list would exceed its compile-time capacity.
    Capacity,
    /// A track holds no step, or the ego lacks part of its history.
    ShortHistory,
    /// A tensor or parameter slice has the wrong length for the op.
    Shape,
    /// The blob ends before its header says it does.
    Truncated,
    /// The blob does not start with `EOMQ`.
    BadMagic,
    /// The blob's format version is not the one this kernel reads.
    UnsupportedVersion(u16),
    /// The blob has bytes past the length its header gives.
    TrailingBytes,
    /// The blob's CRC-32 does not match its contents.
    Checksum,
    /// The blob was made for another network architecture.
    ArchitectureMismatch,
    /// A layer record disagrees with the architecture spec or with itself
    /// (a section of the wrong length, a shape byte off the spec).
    BadLayer {
        /// Index of the layer in [`arch::LAYERS`].
        layer: u8,
    },
    /// A zero point is outside the blob's activation width, or differs from
    /// the output zero point of the layer that feeds it.
    BadZeroPoint {
        /// Index of the layer in [`arch::LAYERS`].
        layer: u8,
    },
    /// A requantization is outside TFLite's range: the multiplier neither 0
    /// nor in `[2^30, 2^31)`, or the shift outside `quant::MIN_SHIFT..=quant::MAX_SHIFT`
    /// (or, for an addition's inputs, a rescaling that could overflow the sum).
    BadRequantization {
        /// Index of the layer in [`arch::LAYERS`].
        layer: u8,
    },
    /// A weight is outside the symmetric int8 range `[-127, 127]`.
    BadWeight {
        /// Index of the layer in [`arch::LAYERS`].
        layer: u8,
    },
    /// A look-up table (the head's `U5F3` codes, the softmax's exponentials)
    /// holds a value outside its range.
    BadTable {
        /// Index of the layer in [`arch::LAYERS`].
        layer: u8,
    },
    /// The distributional head's trade-off `λ` is outside `1..=2^24` (`Q24`),
    /// or a trade-off was asked of a map head, which has none.
    BadTradeoff {
        /// Index of the layer in [`arch::LAYERS`].
        layer: u8,
    },
    /// The worst-case accumulation of an output channel,
    /// `|bias| + Σ|w| · (2^(bits-1) + |z|)`, does not fit an `i32`: some input would
    /// wrap the accumulator, so the blob cannot be computed exactly.
    AccumulatorRange {
        /// Index of the layer in [`arch::LAYERS`].
        layer: u8,
        /// The output channel.
        channel: u16,
    },
    /// An op's parameters could overflow its `i32` arithmetic on some input
    /// (the op-level twin of [`Error::AccumulatorRange`], for callers that
    /// build op parameters themselves).
    Overflow,
    /// The blob's activation width is not one of 8 to 13 bits.
    BadActivationBits(u16),
    /// An input activation of an op lies outside the width its parameters
    /// give ([`ops::ActivationBits`]): the op's exact-arithmetic bound would
    /// not hold for it.
    ActivationRange,
}

impl core::fmt::Display for Error {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Error::NonFinite => f.write_str("a number is NaN or infinite"),
            Error::DegenerateShape => f.write_str("a shape has no length or no area"),
            Error::Capacity => f.write_str("a list is over its capacity"),
            Error::ShortHistory => f.write_str("a track has too little history"),
            Error::Shape => f.write_str("a tensor has the wrong shape"),
            Error::Truncated => f.write_str("the blob is truncated"),
            Error::BadMagic => f.write_str("not an eomap blob (bad magic)"),
            Error::UnsupportedVersion(v) => write!(f, "unsupported blob version {v}"),
            Error::TrailingBytes => f.write_str("the blob has trailing bytes"),
            Error::Checksum => f.write_str("the blob's checksum does not match (corrupted)"),
            Error::ArchitectureMismatch => f.write_str("the blob is for another architecture"),
            Error::BadLayer { layer } => write!(f, "layer {layer} of the blob is invalid"),
            Error::BadZeroPoint { layer } => write!(f, "layer {layer} of the blob has a zero point out of range"),
            Error::BadRequantization { layer } => {
                write!(f, "layer {layer} of the blob has a multiplier or shift out of range")
            }
            Error::BadWeight { layer } => write!(f, "layer {layer} of the blob has a weight outside [-127, 127]"),
            Error::BadTable { layer } => write!(f, "layer {layer} of the blob has a table entry out of range"),
            Error::BadTradeoff { layer } => write!(
                f,
                "layer {layer}: the trade-off is outside (0, 1], or the head has none (a map head)"
            ),
            Error::AccumulatorRange { layer, channel } => write!(
                f,
                "layer {layer}, output channel {channel}: the worst-case accumulation does not fit 32 bits"
            ),
            Error::Overflow => f.write_str("the op's parameters could overflow its 32-bit arithmetic"),
            Error::BadActivationBits(bits) => {
                write!(f, "the blob's activations have {bits} bits; this kernel runs 8 to 13")
            }
            Error::ActivationRange => f.write_str("an input activation is outside the op's width"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for Error {}
