//! The physics floor: a map never later than the physics prior.
//!
//! The raster's prior channel ([`crate::channel::PRIOR`]) holds, for every
//! cell a seen agent's constant-motion rollout covers, the step it gets
//! there. The floor caps the network's map at that step moved `s` steps
//! earlier, so a vehicle the physics puts in a cell is never left out of it,
//! whatever the network learned about how often simulated vehicles keep
//! their motion. It runs after the head, on the map alone: the network
//! still decides every cell, earlier than the prior wherever it wants.
//!
//! In the blob the floor is the distributional head record's code: 0 for
//! none, `1 + s` for `s` steps (`s` ≤ [`MAX_STEPS`]).

use crate::channel::{prior_step, prior_step_fast};
use crate::geometry::T;
use fixed::types::U5F3;

/// The most steps the prior may be moved earlier (the whole horizon).
pub const MAX_STEPS: u8 = T as u8;

/// The steps a blob's floor code stands for; `None` for 0 (no floor) or a
/// code past `1 + MAX_STEPS`.
pub const fn steps_of(code: u16) -> Option<u8> {
    if code == 0 || code > 1 + MAX_STEPS as u16 {
        None
    } else {
        Some((code - 1) as u8)
    }
}

/// The code for `steps` (`None`: no floor), or `None` past [`MAX_STEPS`].
pub const fn code_of(steps: Option<u8>) -> Option<u16> {
    match steps {
        None => Some(0),
        Some(s) if s <= MAX_STEPS => Some(1 + s as u16),
        Some(_) => None,
    }
}

/// Whether a blob may hold `code`.
pub const fn valid_code(code: u16) -> bool {
    code <= 1 + MAX_STEPS as u16
}

/// Caps each cell of `cells` the prior covers at step `k` at
/// `max(k − steps, 0)`; cells it does not cover keep their value. `prior`
/// is the raster's prior plane, cell for cell (a shorter one floors only the
/// cells it has).
pub fn floor_by_prior(cells: &mut [U5F3], prior: &[i8], steps: u8) {
    for (cell, &value) in cells.iter_mut().zip(prior) {
        if let Some(k) = prior_step_fast(value) {
            let cap = U5F3::from_bits((k.saturating_sub(steps as usize) as u8).saturating_mul(8));
            *cell = (*cell).min(cap);
        }
    }
}

/// Reference: the same, the step found by search and the cap in wide integers.
pub fn floor_by_prior_reference(cells: &mut [U5F3], prior: &[i8], steps: u8) {
    for (cell, &value) in cells.iter_mut().zip(prior) {
        if let Some(k) = prior_step(value) {
            let cap = (k as i64 - steps as i64).max(0) * 8;
            let bits = (cell.to_bits() as i64).min(cap);
            *cell = U5F3::from_bits(u8::try_from(bits).unwrap_or(u8::MAX));
        }
    }
}
