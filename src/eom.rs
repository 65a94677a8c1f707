//! The output: the earliest occupancy map, and the planner's question to it.

use crate::coverage::box_cells;
use crate::error::Error;
use crate::geometry::Pose;
use crate::geometry::{Cell, GRID, T};
use fixed::types::U5F3;

/// Earliest occupancy time of every cell, in steps of `DT` with 1/8-step
/// resolution, `0 ..= T`. `T` means "free for the whole horizon"; 0 means
/// occupied now or not drivable.
// `repr(transparent)`: the layout is the cells' bytes, so C callers (`eomap-ffi`) can own the storage.
#[derive(Clone, PartialEq, Eq)]
#[repr(transparent)]
pub struct Eom(pub [[U5F3; GRID]; GRID]);

impl core::fmt::Debug for Eom {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Eom {{ digest: {:08x} }}", self.digest())
    }
}

#[cfg(feature = "defmt")]
impl defmt::Format for Eom {
    fn format(&self, f: defmt::Formatter<'_>) {
        defmt::write!(f, "Eom {{ digest: {=u32:08x} }}", self.digest())
    }
}

/// The horizon as a cell value.
pub const HORIZON: U5F3 = U5F3::from_bits((T * 8) as u8);

impl Eom {
    /// Every cell free for the whole horizon.
    pub const fn free() -> Self {
        Self([[HORIZON; GRID]; GRID])
    }

    /// The value of one cell.
    pub fn get(&self, cell: Cell) -> U5F3 {
        self.0[cell.row as usize % GRID][cell.col as usize % GRID]
    }

    /// All cells, row-major.
    pub fn cells(&self) -> &[U5F3] {
        self.0.as_flattened()
    }

    /// All cells, row-major, for writing.
    pub fn cells_mut(&mut self) -> &mut [U5F3] {
        self.0.as_flattened_mut()
    }

    /// The `U5F3` bit patterns, row-major (8 · steps).
    pub fn bits(&self) -> impl Iterator<Item = u8> + '_ {
        self.cells().iter().map(|v| v.to_bits())
    }

    /// A map from row-major bit patterns; `None` on a wrong length or a value past `T`.
    pub fn from_bits(bits: &[u8]) -> Option<Self> {
        if bits.len() != GRID * GRID || bits.iter().any(|&b| b > HORIZON.to_bits()) {
            return None;
        }
        let mut eom = Self::free();
        for (cell, &b) in eom.cells_mut().iter_mut().zip(bits) {
            *cell = U5F3::from_bits(b);
        }
        Some(eom)
    }

    /// CRC-32 of the bit patterns: what firmware prints and host tests compare.
    pub fn digest(&self) -> u32 {
        crate::crc::crc32(self.bits())
    }

    /// The first point where a candidate ego trajectory may meet another vehicle.
    ///
    /// `trajectory[k]` is the ego pose (ego frame of now) at step `k`, `k = 0`
    /// being now; poses from `T` on are past the horizon and not judged. The
    /// ego box (`length` x `width`) at step `k` conflicts with a cell whose
    /// earliest occupancy `E` is below the horizon and `E <= k + margin_steps`:
    /// a vehicle may be there by the time the ego is, less the margin. Cells
    /// outside the region cannot be judged and are skipped. The answer is the
    /// earliest such step, and its first cell in row-major order.
    pub fn first_conflict(
        &self,
        trajectory: &[Pose],
        length: f32,
        width: f32,
        margin_steps: u8,
    ) -> Result<Verdict, Error> {
        if !(length.is_finite() && width.is_finite()) {
            return Err(Error::NonFinite);
        }
        if length <= 0.0 || width <= 0.0 {
            return Err(Error::DegenerateShape);
        }
        if trajectory
            .iter()
            .any(|p| !(p.x.is_finite() && p.y.is_finite() && p.heading.is_finite()))
        {
            return Err(Error::NonFinite);
        }
        let cells = self.cells();
        for (step, &pose) in trajectory.iter().enumerate().take(T) {
            let limit = ((step + margin_steps as usize) * 8).min(u8::MAX as usize);
            let mut hit = None;
            box_cells(pose, length, width, |index| {
                let Some(&earliest) = cells.get(index) else {
                    return;
                };
                if hit.is_none() && earliest < HORIZON && earliest.to_bits() as usize <= limit {
                    hit = Cell::new(index / GRID, index % GRID).map(|cell| (cell, earliest));
                }
            });
            if let Some((cell, earliest)) = hit {
                return Ok(Verdict::Conflict {
                    step: step as u8,
                    cell,
                    earliest,
                });
            }
        }
        Ok(Verdict::Clear)
    }
}

/// The planner query's answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// No cell of the trajectory may be occupied in time.
    Clear,
    /// The first conflict.
    Conflict {
        /// Step of the trajectory (`k · DT` seconds from now).
        step: u8,
        /// The cell.
        cell: Cell,
        /// Its earliest occupancy time, in steps.
        earliest: U5F3,
    },
}

#[cfg(feature = "defmt")]
impl defmt::Format for Verdict {
    fn format(&self, f: defmt::Formatter<'_>) {
        match self {
            Verdict::Clear => defmt::write!(f, "Clear"),
            Verdict::Conflict { step, cell, earliest } => {
                defmt::write!(
                    f,
                    "Conflict at step {=u8} cell ({=u8}, {=u8}), earliest {=u8}/8",
                    step,
                    cell.row,
                    cell.col,
                    earliest.to_bits()
                )
            }
        }
    }
}

/// A float prediction in steps as a cell value: `floor(8 · clamp(p, 0, T)) / 8`
/// (rounding down is the safe side). NaN becomes 0, the most cautious value.
pub fn quantize_time(p: f32) -> U5F3 {
    let clamped = if p.is_nan() { 0.0 } else { p.clamp(0.0, T as f32) };
    U5F3::from_bits(micromath::F32Ext::floor(8.0 * clamped) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::cell_of;

    #[test]
    fn quantize_time_rounds_down_and_clamps() {
        assert_eq!(quantize_time(3.99).to_bits(), 31);
        assert_eq!(quantize_time(-1.0).to_bits(), 0);
        assert_eq!(quantize_time(31.0), HORIZON);
        assert_eq!(quantize_time(f32::NAN).to_bits(), 0);
    }

    #[test]
    fn planner_finds_the_first_conflict() {
        let mut eom = Eom::free();
        // A vehicle may reach the cell 20 m ahead at step 12 (1.2 s).
        let cell = cell_of(crate::geometry::Point::new(20.0, 0.2)).unwrap();
        eom.0[cell.row as usize][cell.col as usize] = U5F3::from_num(12);
        // The ego at 10 m/s reaches 20 m at step 20: later than 12, conflict.
        let fast: [Pose; 30] = core::array::from_fn(|k| Pose::new(k as f32, 0.0, 0.0));
        let verdict = eom.first_conflict(&fast, 4.5, 1.9, 0).unwrap();
        assert!(
            matches!(verdict, Verdict::Conflict { cell: c, .. } if c == cell),
            "{verdict:?}"
        );
        // Staying put is clear; so is a trajectory that passes 20 m before step 12 minus the margin.
        let stay = [Pose::default(); 30];
        assert_eq!(eom.first_conflict(&stay, 4.5, 1.9, 2).unwrap(), Verdict::Clear);
        let rush: [Pose; 30] = core::array::from_fn(|k| Pose::new(4.0 * k as f32, 0.0, 0.0));
        let verdict = eom.first_conflict(&rush, 4.5, 1.9, 2).unwrap();
        assert_eq!(verdict, Verdict::Clear, "at 40 m/s the ego is past 20 m by step 6");
        assert_eq!(eom.first_conflict(&stay, f32::NAN, 1.9, 0), Err(Error::NonFinite));
        assert_eq!(eom.first_conflict(&stay, 0.0, 1.9, 0), Err(Error::DegenerateShape));
    }
}
