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
//! A **dilated** floor first spreads the prior by one or two cells through
//! the drivable area, as the physics baselines' dilation spreads their
//! maps: each pass, a cell takes the earliest step of itself and of its
//! drivable 3x3 neighbours. It covers what a rollout of the present box
//! misses by a cell or two: recorded boxes that jitter, a vehicle's corners
//! as it turns. The prior channel is unchanged, so the network's input does
//! not depend on the floor.
//!
//! In the blob the floor is the distributional head record's code: 0 for
//! none, `1 + d · CODES_PER_DILATION + s` for `s` steps (`s` ≤
//! [`MAX_STEPS`]) and `d` cells of dilation (`d` ≤ [`MAX_DILATION`]). The
//! undilated codes are those from before the dilation, and a kernel from
//! before it refuses the dilated ones rather than flooring without it.

use crate::channel::{prior_step, prior_step_fast, NO_STEP};
use crate::geometry::{CELLS, GRID, T};
use fixed::types::U5F3;

/// The most steps the prior may be moved earlier (the whole horizon).
pub const MAX_STEPS: u8 = T as u8;

/// The most cells the prior may be dilated by.
pub const MAX_DILATION: u8 = 2;

/// Codes of one dilation: one for each step count.
pub const CODES_PER_DILATION: u16 = 1 + MAX_STEPS as u16;

/// The largest code a blob may hold.
const MAX_CODE: u16 = CODES_PER_DILATION * (1 + MAX_DILATION as u16);

/// A physics floor: how far earlier than the prior's step, and by how many
/// cells the prior is dilated first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Floor {
    /// Steps the prior's step is moved earlier (at most [`MAX_STEPS`]).
    pub steps: u8,
    /// Cells the prior is dilated by through the drivable area first (at
    /// most [`MAX_DILATION`]; 0: not dilated).
    pub dilation: u8,
}

impl Floor {
    /// The floor at the prior's step moved `steps` earlier, not dilated.
    pub const fn plain(steps: u8) -> Self {
        Floor { steps, dilation: 0 }
    }

    /// The same, the prior dilated by `cells` first.
    pub const fn dilated(steps: u8, cells: u8) -> Self {
        Floor { steps, dilation: cells }
    }
}

/// The floor a blob's code stands for; `None` for 0 (no floor) or a code
/// no floor has.
pub const fn floor_of(code: u16) -> Option<Floor> {
    if code == 0 || code > MAX_CODE {
        return None;
    }
    let index = code - 1;
    Some(Floor {
        steps: (index % CODES_PER_DILATION) as u8,
        dilation: (index / CODES_PER_DILATION) as u8,
    })
}

/// The code for `floor` (`None`: no floor), or `None` past [`MAX_STEPS`]
/// or [`MAX_DILATION`].
pub const fn code_of(floor: Option<Floor>) -> Option<u16> {
    match floor {
        None => Some(0),
        Some(Floor { steps, dilation }) if steps > MAX_STEPS || dilation > MAX_DILATION => None,
        Some(Floor { steps, dilation }) => Some(1 + dilation as u16 * CODES_PER_DILATION + steps as u16),
    }
}

/// Whether a blob may hold `code`.
pub const fn valid_code(code: u16) -> bool {
    code <= MAX_CODE
}

/// Caps `cells` (the map, row-major) by `floor`: [`floor_by_prior`] or
/// [`floor_by_dilated_prior`]. `prior` and `drivable` are the raster's
/// planes.
pub fn apply(cells: &mut [U5F3], prior: &[i8], drivable: &[i8], floor: Floor) {
    match floor.dilation {
        0 => floor_by_prior(cells, prior, floor.steps),
        cells_by => floor_by_dilated_prior(cells, prior, drivable, floor.steps, cells_by),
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

/// One row of `plane` where the cell is drivable ([`NO_STEP`] elsewhere),
/// each the earliest of itself and its two neighbours in the row.
fn row_of_drivable_minima(plane: &[u8; CELLS], drivable: &[i8], row: usize, out: &mut [u8; GRID]) {
    let mut masked = [NO_STEP; GRID];
    let steps = plane.get(row * GRID..(row + 1) * GRID).unwrap_or_default();
    let on_road = drivable.get(row * GRID..).unwrap_or_default();
    for (col, (m, &k)) in masked.iter_mut().zip(steps).enumerate() {
        if on_road.get(col).is_some_and(|&d| d > 0) {
            *m = k;
        }
    }
    for (col, o) in out.iter_mut().enumerate() {
        let at = |c: Option<usize>| c.and_then(|c| masked.get(c)).copied().unwrap_or(NO_STEP);
        *o = at(col.checked_sub(1)).min(at(Some(col))).min(at(Some(col + 1)));
    }
}

/// One pass of the dilation, in place: each cell of `plane` (steps,
/// [`NO_STEP`] for none) takes the earliest of itself and of its drivable
/// 3x3 neighbours. Row `r` is written once rows `r - 1..=r + 1` have
/// given their minima, which a ring of three rows holds, so the pass needs
/// no second plane.
fn dilate_once(plane: &mut [u8; CELLS], drivable: &[i8]) {
    // ring[r % 3] holds row r's minima for r in row-1..=row+1.
    let mut ring = [[NO_STEP; GRID]; 3];
    row_of_drivable_minima(plane, drivable, 0, &mut ring[0]);
    for row in 0..GRID {
        let next = &mut ring[(row + 1) % 3];
        match row + 1 < GRID {
            true => row_of_drivable_minima(plane, drivable, row + 1, next),
            false => *next = [NO_STEP; GRID],
        }
        let [a, b, c] = &ring;
        let neighbours = a.iter().zip(b).zip(c).map(|((a, b), c)| *a.min(b).min(c));
        let own = plane.get_mut(row * GRID..(row + 1) * GRID).unwrap_or_default();
        for (k, n) in own.iter_mut().zip(neighbours) {
            *k = (*k).min(n);
        }
    }
}

/// The dilated floor: caps each cell at `max(k − steps, 0)`, `k` its step
/// after the prior (a cell's step, [`NO_STEP`] where none covers it) is
/// dilated `cells` times through the drivable area (`drivable` > 0: each
/// pass, a cell takes the earliest step of itself and of its drivable 3x3
/// neighbours); a cell still uncovered keeps its value. The planes are
/// `GRID` x `GRID`, row-major; values past a shorter plane's end count as
/// uncovered (prior) and not drivable.
///
/// The steps are dilated in a plane of `CELLS` bytes on the stack, each
/// pass in place ([`dilate_once`]).
pub fn floor_by_dilated_prior(cells: &mut [U5F3], prior: &[i8], drivable: &[i8], steps: u8, dilation: u8) {
    let mut plane = [NO_STEP; CELLS];
    for (k, &v) in plane.iter_mut().zip(prior) {
        *k = prior_step_fast(v).map_or(NO_STEP, |k| k as u8);
    }
    for _ in 0..dilation {
        dilate_once(&mut plane, drivable);
    }
    for (cell, &k) in cells.iter_mut().zip(&plane) {
        if k != NO_STEP {
            *cell = (*cell).min(cap_at(k, steps));
        }
    }
}

/// Reference: the same, each pass reading every cell's nine neighbours one
/// by one from the last pass's plane into a new one, the step found by
/// search and the cap in wide integers.
pub fn floor_by_dilated_prior_reference(cells: &mut [U5F3], prior: &[i8], drivable: &[i8], steps: u8, dilation: u8) {
    let index = |r: i64, c: i64| -> Option<usize> {
        let inside = (0..GRID as i64).contains(&r) && (0..GRID as i64).contains(&c);
        usize::try_from(r * GRID as i64 + c).ok().filter(|_| inside)
    };
    let drivable_at = |r: i64, c: i64| index(r, c).and_then(|at| drivable.get(at)).is_some_and(|&d| d > 0);
    let mut last: [Option<usize>; CELLS] = [None; CELLS];
    for (k, v) in last.iter_mut().zip(prior) {
        *k = prior_step(*v);
    }
    for _ in 0..dilation {
        let mut next = last;
        for (at, k) in next.iter_mut().enumerate() {
            let (r, c) = ((at / GRID) as i64, (at % GRID) as i64);
            for dr in -1..=1 {
                for dc in -1..=1 {
                    let neighbour = index(r + dr, c + dc).and_then(|j| last.get(j)).copied().flatten();
                    if let (true, Some(n)) = (drivable_at(r + dr, c + dc), neighbour) {
                        *k = Some(k.map_or(n, |e| e.min(n)));
                    }
                }
            }
        }
        last = next;
    }
    for (cell, k) in cells.iter_mut().zip(last) {
        if let Some(k) = k {
            let cap = (k as i64 - steps as i64).max(0) * 8;
            let bits = (cell.to_bits() as i64).min(cap);
            *cell = U5F3::from_bits(u8::try_from(bits).unwrap_or(u8::MAX));
        }
    }
}
