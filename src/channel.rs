//! The network's input channels: their order and how each encodes what it
//! shows. This is the contract between the rasterizer ([`crate::raster`]),
//! the architecture spec ([`crate::arch`], which takes its input width from
//! [`COUNT`]), the host's training data and the float model. It depends on
//! [`crate::geometry`] only.

use crate::geometry::T;

/// Drivable area: 127 inside, 0 outside.
pub const DRIVABLE: usize = 0;
/// cos(lane heading - ego heading) x 127, 0 off-lane.
pub const LANE_COS: usize = 1;
/// sin(lane heading - ego heading) x 127, 0 off-lane.
pub const LANE_SIN: usize = 2;
/// Crosswalks: 127 / 0.
pub const CROSSWALK: usize = 3;
/// Vehicle history boxes with fade.
pub const VEHICLES: usize = 4;
/// Pedestrian and cyclist history boxes with fade.
pub const VULNERABLE: usize = 5;
/// The ego's own history boxes with fade.
pub const EGO: usize = 6;
/// Physics prior: the earliest step `k` at which the constant magnitude of
/// acceleration and yaw rate rollout of a seen agent covers the cell, as
/// `round(127·(T − k)/T)` (127 = occupied now), 0 where none does.
pub const PRIOR: usize = 7;
/// Number of channels.
pub const COUNT: usize = 8;

/// Value of a filled map cell, and of the present box in the fading
/// history and prior channels.
pub const FULL: i8 = 127;

/// The prior channel's value for step `k`: `round(127·(T − k)/T)`.
pub const fn prior_value(k: usize) -> i8 {
    let left = T.saturating_sub(k);
    ((left * FULL as usize + T / 2) / T) as i8
}

/// The step a prior channel value stands for: the `k < T` with
/// [`prior_value`]`(k) == value`, `None` for 0 (no seen agent's rollout
/// covers the cell) and for a value no step gives. Values are about 4.2
/// apart, so the step is exact.
pub const fn prior_step(value: i8) -> Option<usize> {
    let mut k = 0;
    while k < T {
        if prior_value(k) == value {
            return Some(k);
        }
        k += 1;
    }
    None
}

/// [`NO_STEP`] or the step of every prior channel value, indexed by the
/// value's byte (`value as u8`): [`prior_step`] as one load per cell.
pub const PRIOR_STEP_OF: [u8; 256] = {
    let mut table = [NO_STEP; 256];
    let mut k = 0;
    while k < T {
        table[prior_value(k) as u8 as usize] = k as u8;
        k += 1;
    }
    table
};

/// [`PRIOR_STEP_OF`]'s entry for a value no step gives (0 among them).
pub const NO_STEP: u8 = u8::MAX;

/// [`prior_step`] by [`PRIOR_STEP_OF`].
#[inline(always)]
pub fn prior_step_fast(value: i8) -> Option<usize> {
    match PRIOR_STEP_OF[value as u8 as usize] {
        NO_STEP => None,
        k => Some(k as usize),
    }
}
