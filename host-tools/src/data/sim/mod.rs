//! Synthetic traffic with unseen vehicles.
//!
//! A scene is a random [`layout`] (straight road, curve, 4-way or T junction,
//! merge; 1-3 lanes per direction, lane width 3-3.8 m, random rotation and
//! offset) with traffic run at 10 Hz:
//!
//! - vehicles (cars, vans, trucks, buses, with realistic sizes) arrive at the
//!   map's entry lanes at a random rate per scene, from light to dense, and
//!   follow a route chosen turn by turn through the lane graph;
//! - longitudinal control is the Intelligent Driver Model: the leader is the
//!   nearest road user on the vehicle's own path ahead (same lane, merges,
//!   crossing pedestrians), and a red signal or a stop line is a standing
//!   leader at the lane end;
//! - junctions are signalised (two phases, permitted left turns yield to
//!   oncoming traffic) or priority junctions where the side road stops and
//!   waits for a clear junction;
//! - parked vehicles stand on parking strips, cyclists ride the outermost
//!   lanes, pedestrians walk over crosswalks;
//! - the ego is one more vehicle. Samples are taken every 0.5 s of its drive
//!   once the traffic has warmed up, each with 2 s of history and 3 s of
//!   future.
//!
//! Unseen vehicles then come naturally: oncoming and crossing traffic that
//! enters the critical region within the 3 s; with [`occlusion`] also the
//! road users hidden behind others.

pub mod layout;
pub mod occlusion;
mod traffic;

pub use occlusion::hide_occluded;
pub use traffic::{arrival_rates, parse_scene_id, sample_times, simulate_scene, ArrivalRates, VEHICLE_RATE};
