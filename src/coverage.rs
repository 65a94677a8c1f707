//! Which cells a shape covers: the one definition the rasterizer, the
//! planner query ([`crate::Eom::first_conflict`]) and the host's ground truth
//! and baselines share, so they can never disagree about a box or a lane.
//!
//! - an agent box covers every cell it overlaps ([`box_cells`], a separating-axis
//!   test), so small or thin agents never fall between cell centres;
//! - map polygons and lane corridors cover the cells whose centre is inside
//!   them ([`polygon_cells`], [`lane_cells`]).
//!
//! Each walks a [`CellRange`] (the shape's bounding rows and columns clipped
//! to the grid) with [`CellRange::for_each`]. It depends on [`crate::geometry`] only. Maths is `f32` through
//! `micromath` (called by path: with `std` on, a method call would pick std's
//! different `sin`), so coverage is bit-exact on the host and the Cortex-M7.

use crate::geometry::{cell_centre, col_of, row_of, sqrt, Point, Pose, CELL_M, GRID};
use micromath::F32Ext;

/// A rectangle of grid cells, rows `first_row..=last_row` by columns
/// `first_col..=last_col`, visited row by row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CellRange {
    rows: (usize, usize),
    cols: (usize, usize),
}

impl CellRange {
    /// The cells overlapped by the fractional row span `rows` and column span
    /// `cols` (each `(low, high)` in cell units, as [`row_of`] and [`col_of`]
    /// give them), clipped to the grid; `None` when that misses the grid or a
    /// bound is not finite.
    pub fn new(rows: (f32, f32), cols: (f32, f32)) -> Option<Self> {
        Some(Self {
            rows: span(rows.0, rows.1)?,
            cols: span(cols.0, cols.1)?,
        })
    }

    /// Calls `f(row, col)` for every cell, row by row. Plain nested loops,
    /// not an `Iterator`: on the Cortex-M7 a stepping iterator cost the
    /// rasterizer 30 % more instructions (measured, `eomap firmware`).
    #[inline(always)]
    pub fn for_each(self, mut f: impl FnMut(usize, usize)) {
        for row in self.rows.0..=self.rows.1 {
            for col in self.cols.0..=self.cols.1 {
                f(row, col);
            }
        }
    }
}

/// Inclusive cell indices along one axis overlapped by `[lo, hi]`, clipped.
fn span(lo: f32, hi: f32) -> Option<(usize, usize)> {
    if !(lo.is_finite() && hi.is_finite()) || hi < 0.0 || lo >= GRID as f32 {
        return None;
    }
    let first = F32Ext::floor(lo).max(0.0) as usize;
    let last = (F32Ext::floor(hi) as usize).min(GRID - 1);
    (first <= last).then_some((first, last))
}

/// Calls `f(index)` for every cell an oriented box overlaps (separating axes).
///
/// The box is centred on `pose` with `length` along the heading and `width`
/// across. Touching a cell only along its border does not count.
pub fn box_cells(pose: Pose, length: f32, width: f32, mut f: impl FnMut(usize)) {
    let (sin, cos) = (F32Ext::sin(pose.heading), F32Ext::cos(pose.heading));
    let (abs_sin, abs_cos) = (sin.abs(), cos.abs());
    let (half_l, half_w) = (0.5 * length, 0.5 * width);
    let half_cell = 0.5 * CELL_M;
    // Half extents of the box along the ego axes.
    let reach_x = half_l * abs_cos + half_w * abs_sin;
    let reach_y = half_l * abs_sin + half_w * abs_cos;
    // Half extent of a cell along the box axes.
    let cell_reach = half_cell * (abs_cos + abs_sin);

    let range = CellRange::new(
        (row_of(pose.x + reach_x), row_of(pose.x - reach_x)),
        (col_of(pose.y + reach_y), col_of(pose.y - reach_y)),
    );
    let Some(range) = range else { return };
    range.for_each(|row, col| {
        let centre = cell_centre(row, col);
        let (dx, dy) = (centre.x - pose.x, centre.y - pose.y);
        let separated = dx.abs() >= reach_x + half_cell
            || dy.abs() >= reach_y + half_cell
            || (dx * cos + dy * sin).abs() >= half_l + cell_reach
            || (dy * cos - dx * sin).abs() >= half_w + cell_reach;
        if !separated {
            f(row * GRID + col);
        }
    });
}

/// Calls `f(index)` for every cell whose centre is inside the polygon (even-odd rule).
pub fn polygon_cells(points: &[Point], mut f: impl FnMut(usize)) {
    let Some(first) = points.first() else {
        return;
    };
    let (mut lo, mut hi) = (*first, *first);
    for p in points {
        lo = Point::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Point::new(hi.x.max(p.x), hi.y.max(p.y));
    }
    let range = CellRange::new(
        (row_of(hi.x) - 0.5, row_of(lo.x) - 0.5 + 1.0),
        (col_of(hi.y) - 0.5, col_of(lo.y) - 0.5 + 1.0),
    );
    let Some(range) = range else { return };
    range.for_each(|row, col| {
        if contains(points, cell_centre(row, col)) {
            f(row * GRID + col);
        }
    });
}

/// Even-odd point-in-polygon test (a ray towards +y).
pub fn contains(points: &[Point], p: Point) -> bool {
    let mut inside = false;
    let mut prev = match points.last() {
        Some(&last) => last,
        None => return false,
    };
    for &cur in points {
        if (cur.x > p.x) != (prev.x > p.x) {
            let y_cross = prev.y + (p.x - prev.x) * (cur.y - prev.y) / (cur.x - prev.x);
            if p.y < y_cross {
                inside = !inside;
            }
        }
        prev = cur;
    }
    inside
}

/// Calls `f(index, cos, sin)` for every cell whose centre lies within half
/// the lane `width` of a segment of the `centre` line, with the direction of
/// travel of that segment relative to the ego heading.
pub fn lane_cells(centre: &[Point], width: f32, mut f: impl FnMut(usize, f32, f32)) {
    let half_width = 0.5 * width;
    for pair in centre.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        let length_sq = dx * dx + dy * dy;
        if length_sq <= 0.0 || !length_sq.is_finite() {
            continue;
        }
        let length = sqrt(length_sq);
        let (cos, sin) = (dx / length, dy / length);
        let range = CellRange::new(
            (
                row_of(a.x.max(b.x) + half_width) - 0.5,
                row_of(a.x.min(b.x) - half_width) + 0.5,
            ),
            (
                col_of(a.y.max(b.y) + half_width) - 0.5,
                col_of(a.y.min(b.y) - half_width) + 0.5,
            ),
        );
        let Some(range) = range else { continue };
        range.for_each(|row, col| {
            let c = cell_centre(row, col);
            let (px, py) = (c.x - a.x, c.y - a.y);
            let along = (px * dx + py * dy) / length_sq;
            let t = along.clamp(0.0, 1.0);
            let (ex, ey) = (px - t * dx, py - t * dy);
            if ex * ex + ey * ey <= half_width * half_width {
                f(row * GRID + col, cos, sin);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::cell_of;

    #[test]
    fn thin_agent_between_centres_is_still_drawn() {
        let mut hits = 0;
        // 0.1 m wide, sitting exactly on a cell border line.
        box_cells(Pose::new(10.0, 0.0, 0.0), 0.1, 0.1, |_| hits += 1);
        assert!(hits >= 1);
    }

    #[test]
    fn box_covers_its_centre_cell_and_not_far_cells() {
        let pose = Pose::new(12.3, -4.1, 0.7);
        let centre = cell_of(pose.centre()).unwrap().index();
        let mut cells = heapless::Vec::<usize, 256>::new();
        box_cells(pose, 4.0, 2.0, |i| cells.push(i).unwrap());
        assert!(cells.contains(&centre));
        for &i in &cells {
            let c = cell_centre(i / GRID, i % GRID);
            let d = ((c.x - pose.x).powi(2) + (c.y - pose.y).powi(2)).sqrt();
            assert!(d < 2.3 + CELL_M, "cell {i} at {d} m");
        }
    }

    #[test]
    fn a_cell_range_is_clipped_and_visits_every_cell_once() {
        let range = CellRange::new((-3.2, 1.5), (62.0, 80.0)).unwrap();
        let mut cells = heapless::Vec::<(usize, usize), 8>::new();
        range.for_each(|row, col| cells.push((row, col)).unwrap());
        assert_eq!(&cells[..], &[(0, 62), (0, 63), (1, 62), (1, 63)]);
        assert_eq!(CellRange::new((64.0, 70.0), (0.0, 1.0)), None);
        assert_eq!(CellRange::new((0.0, f32::NAN), (0.0, 1.0)), None);
    }

    #[test]
    fn a_lane_covers_the_cells_along_its_centre_line() {
        let centre = [Point::new(20.0, -25.0), Point::new(20.0, 25.0)];
        let mut rows = heapless::Vec::<usize, 8>::new();
        let mut cells = 0;
        lane_cells(&centre, 3.5, |i, cos, sin| {
            assert_eq!((cos, sin), (0.0, 1.0));
            cells += 1;
            if !rows.contains(&(i / GRID)) {
                rows.push(i / GRID).unwrap();
            }
        });
        assert!((4..=5).contains(&rows.len()), "{rows:?}");
        assert_eq!(cells, rows.len() * GRID);
    }
}
