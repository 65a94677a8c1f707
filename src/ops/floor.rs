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
//! A **dilated** floor first spreads the prior to each cell's 3x3
//! neighbourhood of drivable cells, as the physics baselines' dilation
//! spreads their maps: a cell takes the earliest step of itself and of its
//! drivable neighbours. It covers what a rollout of the present box misses
//! by a cell: recorded boxes that jitter, a vehicle's corners as it turns.
//! The prior channel is unchanged, so the network's input does not depend
//! on the floor.
//!
//! In the blob the floor is the distributional head record's code: 0 for
//! none, `1 + s` for `s` steps (`s` ≤ [`MAX_STEPS`]), and
//! [`DILATED_CODE`]` + s` for the dilated floor. A kernel from before the
//! dilated floor refuses those codes rather than flooring without the
//! dilation.

use crate::channel::{prior_step, prior_step_fast, NO_STEP};
use crate::geometry::{GRID, T};
use fixed::types::U5F3;

/// The most steps the prior may be moved earlier (the whole horizon).
pub const MAX_STEPS: u8 = T as u8;

/// The first code of a dilated floor (`steps` 0); the plain floor's codes
/// end just below it.
pub const DILATED_CODE: u16 = 2 + MAX_STEPS as u16;

/// A physics floor: how far earlier than the prior's step, and whether the
/// prior is dilated first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Floor {
    /// Steps the prior's step is moved earlier (at most [`MAX_STEPS`]).
    pub steps: u8,
    /// Whether each cell is capped by its drivable neighbours' steps too.
    pub dilated: bool,
}

impl Floor {
    /// The floor at the prior's step moved `steps` earlier, not dilated.
    pub const fn plain(steps: u8) -> Self {
        Floor { steps, dilated: false }
    }

    /// The same, dilated first.
    pub const fn dilated(steps: u8) -> Self {
        Floor { steps, dilated: true }
    }
}

/// The floor a blob's code stands for; `None` for 0 (no floor) or a code
/// no floor has.
pub const fn floor_of(code: u16) -> Option<Floor> {
    if code == 0 || code > DILATED_CODE + MAX_STEPS as u16 {
        None
    } else if code >= DILATED_CODE {
        Some(Floor::dilated((code - DILATED_CODE) as u8))
    } else if code <= 1 + MAX_STEPS as u16 {
        Some(Floor::plain((code - 1) as u8))
    } else {
        None
    }
}

/// The code for `floor` (`None`: no floor), or `None` past [`MAX_STEPS`].
pub const fn code_of(floor: Option<Floor>) -> Option<u16> {
    match floor {
        None => Some(0),
        Some(Floor { steps, .. }) if steps > MAX_STEPS => None,
        Some(Floor { steps, dilated: false }) => Some(1 + steps as u16),
        Some(Floor { steps, dilated: true }) => Some(DILATED_CODE + steps as u16),
    }
}

/// Whether a blob may hold `code`.
pub const fn valid_code(code: u16) -> bool {
    code <= DILATED_CODE + MAX_STEPS as u16
}

/// Caps `cells` (the map, row-major) by `floor`: [`floor_by_prior`] or
/// [`floor_by_dilated_prior`]. `prior` and `drivable` are the raster's
/// planes.
pub fn apply(cells: &mut [U5F3], prior: &[i8], drivable: &[i8], floor: Floor) {
    match floor.dilated {
        false => floor_by_prior(cells, prior, floor.steps),
        true => floor_by_dilated_prior(cells, prior, drivable, floor.steps),
    }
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

/// The cap `steps` earlier than step `k`, as a map value.
fn cap_at(k: u8, steps: u8) -> U5F3 {
    U5F3::from_bits(k.saturating_sub(steps).saturating_mul(8))
}

/// One row of the prior's steps where the cell is drivable ([`NO_STEP`]
/// elsewhere, and past the planes' ends), each the earliest of itself and
/// its two neighbours in the row.
fn row_of_drivable_minima(prior: &[i8], drivable: &[i8], row: usize, out: &mut [u8; GRID]) {
    let mut steps = [NO_STEP; GRID];
    for (col, step) in steps.iter_mut().enumerate() {
        let at = row * GRID + col;
        let is_drivable = drivable.get(at).is_some_and(|&d| d > 0);
        if is_drivable {
            *step = prior
                .get(at)
                .map_or(NO_STEP, |&v| prior_step_fast(v).map_or(NO_STEP, |k| k as u8));
        }
    }
    for (col, o) in out.iter_mut().enumerate() {
        let at = |c: Option<usize>| c.and_then(|c| steps.get(c)).copied().unwrap_or(NO_STEP);
        *o = at(col.checked_sub(1)).min(at(Some(col))).min(at(Some(col + 1)));
    }
}

/// The dilated floor: caps each cell at `max(k − steps, 0)`, `k` the
/// earliest prior step of the cell itself and of its 3x3 neighbours that
/// are drivable (`drivable` > 0); a cell none of them covers keeps its
/// value. The planes are `GRID` x `GRID`, row-major; values past a
/// shorter plane's end count as uncovered (prior) and not drivable.
///
/// The 3x3 minimum is taken as a row minimum, then a minimum of three rows
/// kept in a ring, so each prior value is read once.
pub fn floor_by_dilated_prior(cells: &mut [U5F3], prior: &[i8], drivable: &[i8], steps: u8) {
    // rows[r % 3] holds row r's minima for r in row-1..=row+1.
    let mut rows = [[NO_STEP; GRID]; 3];
    row_of_drivable_minima(prior, drivable, 0, &mut rows[0]);
    for (row, cells_row) in cells.chunks_mut(GRID).enumerate().take(GRID) {
        if row + 1 < GRID {
            row_of_drivable_minima(prior, drivable, row + 1, &mut rows[(row + 1) % 3]);
        } else {
            rows[(row + 1) % 3] = [NO_STEP; GRID];
        }
        let [a, b, c] = &rows;
        let own_row = prior.get(row * GRID..).unwrap_or_default();
        let neighbours = a.iter().zip(b).zip(c).map(|((a, b), c)| *a.min(b).min(c));
        for (col, (cell, k)) in cells_row.iter_mut().zip(neighbours).enumerate() {
            let own = own_row
                .get(col)
                .and_then(|&v| prior_step_fast(v))
                .map_or(NO_STEP, |k| k as u8);
            let k = own.min(k);
            if k != NO_STEP {
                *cell = (*cell).min(cap_at(k, steps));
            }
        }
    }
}

/// Reference: the same, each cell's nine neighbours read one by one, the
/// step found by search and the cap in wide integers.
pub fn floor_by_dilated_prior_reference(cells: &mut [U5F3], prior: &[i8], drivable: &[i8], steps: u8) {
    let step_at = |r: i64, c: i64| -> Option<i64> {
        let inside = (0..GRID as i64).contains(&r) && (0..GRID as i64).contains(&c);
        let at = usize::try_from(r * GRID as i64 + c).ok().filter(|_| inside)?;
        prior.get(at).and_then(|&v| prior_step(v)).map(|k| k as i64)
    };
    let drivable_at = |r: i64, c: i64| -> bool {
        let inside = (0..GRID as i64).contains(&r) && (0..GRID as i64).contains(&c);
        usize::try_from(r * GRID as i64 + c)
            .ok()
            .filter(|_| inside)
            .and_then(|at| drivable.get(at))
            .is_some_and(|&d| d > 0)
    };
    for (at, cell) in cells.iter_mut().enumerate().take(GRID * GRID) {
        let (r, c) = ((at / GRID) as i64, (at % GRID) as i64);
        let mut earliest = step_at(r, c);
        for dr in -1..=1 {
            for dc in -1..=1 {
                if drivable_at(r + dr, c + dc) {
                    if let Some(k) = step_at(r + dr, c + dc) {
                        earliest = Some(earliest.map_or(k, |e| e.min(k)));
                    }
                }
            }
        }
        if let Some(k) = earliest {
            let cap = (k - steps as i64).max(0) * 8;
            let bits = (cell.to_bits() as i64).min(cap);
            *cell = U5F3::from_bits(u8::try_from(bits).unwrap_or(u8::MAX));
        }
    }
}
