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
//! heap, integer arithmetic only (int8 weights, activations of 8 to 16 bits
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
pub mod error;
pub mod geometry;
pub mod kinematics;
pub mod model;
pub mod ops;
pub mod quant;
pub mod raster;
pub mod scene;

pub use blob::Weights;

/// The shipped blob (`weights/eomap-int8.bin`: int8 weights, 16-bit
/// activations, the distributional head with prior offsets at its shipped
/// trade-off, its tie margin and an interpolated 4,096-entry `Q24`
/// probability table, format 8), quantized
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
pub use error::Error;
pub use model::{Decision, Model, Workspace};
pub use raster::Raster;
pub use scene::Scene;
