//! Geometry and time of the critical region, in the ego frame.
//!
//! The ego frame has x forward and y to the left, in metres, with the origin
//! at the ego centre and the ego heading along +x. The critical region runs
//! 40 m ahead, 10 m behind and 25 m to each side (as the paper). It is cut
//! into a `GRID` x `GRID` raster: row 0 is the far front edge, column 0 the
//! left edge, so that "up" in a picture is "ahead" of the car.

/// Rows and columns of every raster and of the [`Eom`](crate::Eom).
pub const GRID: usize = 64;
/// Cells in one raster plane.
pub const CELLS: usize = GRID * GRID;
/// Metres the region reaches ahead of the ego centre.
pub const AHEAD_M: f32 = 40.0;
/// Metres the region reaches behind the ego centre.
pub const BEHIND_M: f32 = 10.0;
/// Metres the region reaches to each side of the ego centre.
pub const SIDE_M: f32 = 25.0;
/// Side of the (square) region in metres.
pub const REGION_M: f32 = AHEAD_M + BEHIND_M;
/// Side of one cell in metres (50 / 64 = 0.78125 m).
pub const CELL_M: f32 = REGION_M / GRID as f32;

/// Time step of tracks, futures and predictions, seconds.
pub const DT: f32 = 0.1;
/// Future horizon in steps (3 s). An EOM value of `T` means "free for the whole horizon".
pub const T: usize = 30;
/// History length in steps of `DT` (2 s).
pub const HISTORY_STEPS: usize = 20;
/// Poses a track holds: the history steps plus the present one.
pub const HISTORY_LEN: usize = HISTORY_STEPS + 1;
/// Number of history frames drawn into the raster.
pub const FRAMES: usize = 5;
/// Steps before the present of each drawn frame, oldest first (-2.0, -1.5, -1.0, -0.5, 0.0 s).
pub const FRAME_STEPS_AGO: [usize; FRAMES] = [20, 15, 10, 5, 0];
/// Raster intensity of each frame, oldest first: a linear fade from 0.4 to 1.0 of 127.
pub const FRAME_INTENSITY: [i8; FRAMES] = [51, 70, 89, 108, 127];

/// A point in the ego frame, metres.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Point {
    /// Metres ahead of the ego centre.
    pub x: f32,
    /// Metres to the left of the ego centre.
    pub y: f32,
}

impl Point {
    /// A point at `(x, y)` metres.
    pub const fn new(x: f32, y: f32) -> Self {
        Self { x, y }
    }

    /// Both coordinates are finite.
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
}

/// A cell of the raster, row-major from the front-left corner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Cell {
    /// Row, 0 at the far front edge.
    pub row: u8,
    /// Column, 0 at the left edge.
    pub col: u8,
}

impl Cell {
    /// The cell at `(row, col)`, or `None` outside the grid.
    pub fn new(row: usize, col: usize) -> Option<Self> {
        (row < GRID && col < GRID).then_some(Self {
            row: row as u8,
            col: col as u8,
        })
    }

    /// Index of the cell in a row-major raster plane.
    pub fn index(self) -> usize {
        self.row as usize * GRID + self.col as usize
    }

    /// The ego-frame centre of the cell.
    pub fn centre(self) -> Point {
        cell_centre(self.row as usize, self.col as usize)
    }
}

/// The ego-frame centre of cell `(row, col)`; rows and columns outside the
/// grid extrapolate the same lattice.
pub fn cell_centre(row: usize, col: usize) -> Point {
    Point {
        x: AHEAD_M - (row as f32 + 0.5) * CELL_M,
        y: SIDE_M - (col as f32 + 0.5) * CELL_M,
    }
}

/// Fractional row of an ego-frame `x` (row `r` covers `(r, r + 1]`).
pub fn row_of(x: f32) -> f32 {
    (AHEAD_M - x) / CELL_M
}

/// Fractional column of an ego-frame `y` (column `c` covers `[c, c + 1)`).
pub fn col_of(y: f32) -> f32 {
    (SIDE_M - y) / CELL_M
}

/// The cell containing an ego-frame point, or `None` outside the region.
///
/// Cell `(r, c)` covers x in `[40 - (r+1)·cell, 40 - r·cell)` and
/// y in `(25 - (c+1)·cell, 25 - c·cell]`, as the design contract fixes.
pub fn cell_of(p: Point) -> Option<Cell> {
    if !p.is_finite() || !in_region(p) {
        return None;
    }
    // Rows are open at the front (x = 40 is outside) and closed at the back: (40 - x) / cell in (r, r + 1].
    let row = (micromath::F32Ext::ceil(row_of(p.x)) as isize - 1).max(0);
    // Columns are closed on the left (y = 25 is column 0): (25 - y) / cell in [c, c + 1).
    let col = micromath::F32Ext::floor(col_of(p.y)) as isize;
    Cell::new(row as usize, col as usize)
}

/// The point lies in the critical region (front and right edges open, as the cells).
pub fn in_region(p: Point) -> bool {
    p.x < AHEAD_M && p.x >= -BEHIND_M && p.y <= SIDE_M && p.y > -SIDE_M
}

/// Square root to f32 precision on every target: micromath's fast estimate
/// (a few per cent off) refined by three Newton steps, in plain f32 arithmetic.
pub fn sqrt(x: f32) -> f32 {
    if x <= 0.0 || !x.is_finite() {
        return if x == 0.0 { 0.0 } else { x.max(0.0) };
    }
    let mut s = micromath::F32Ext::sqrt(x);
    s = 0.5 * (s + x / s);
    s = 0.5 * (s + x / s);
    0.5 * (s + x / s)
}

/// A pose in the ego frame: centre and heading (radians, 0 = ego heading, counter-clockwise).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Pose {
    /// Metres ahead of the ego centre.
    pub x: f32,
    /// Metres left of the ego centre.
    pub y: f32,
    /// Radians from the ego heading, counter-clockwise.
    pub heading: f32,
}

impl Pose {
    /// A pose at `(x, y)` with `heading`.
    pub const fn new(x: f32, y: f32, heading: f32) -> Self {
        Self { x, y, heading }
    }

    /// The centre as a point.
    pub fn centre(self) -> Point {
        Point::new(self.x, self.y)
    }

    pub(crate) fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.heading.is_finite()
    }
}

/// An angle (difference) in [-π, π]: the one wrap of the kernel and the host tools.
pub fn wrap_angle(a: f32) -> f32 {
    use core::f32::consts::TAU;
    a - TAU * micromath::F32Ext::round(a / TAU)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_size_is_the_contracts() {
        assert_eq!(CELL_M, 0.78125);
        assert_eq!(REGION_M, 2.0 * SIDE_M);
    }

    #[test]
    fn corners_map_to_corner_cells() {
        assert_eq!(cell_of(Point::new(39.99, 25.0)), Cell::new(0, 0));
        assert_eq!(cell_of(Point::new(-10.0, -24.99)), Cell::new(63, 63));
        assert_eq!(cell_of(Point::new(40.0, 0.0)), None);
        assert_eq!(cell_of(Point::new(0.0, -25.0)), None);
        assert_eq!(cell_of(Point::new(f32::NAN, 0.0)), None);
    }

    #[test]
    fn centres_round_trip() {
        for row in 0..GRID {
            for col in 0..GRID {
                let cell = Cell::new(row, col).unwrap();
                assert_eq!(cell_of(cell.centre()), Some(cell));
            }
        }
    }

    #[test]
    fn sqrt_is_accurate() {
        for &x in &[1e-6f32, 0.5, 2.0, 2500.0, 1e6] {
            let s = sqrt(x);
            assert!((s * s / x - 1.0).abs() < 1e-6, "{x}: {s}");
        }
        assert_eq!(sqrt(0.0), 0.0);
        assert_eq!(sqrt(-1.0), 0.0);
    }

    #[test]
    fn ego_sits_in_row_51() {
        // 40 m ahead / 0.78125 m = 51.2 rows: the ego centre is in row 51, between columns 31 and 32.
        assert_eq!(cell_of(Point::new(0.0, 0.01)), Cell::new(51, 31));
        assert_eq!(cell_of(Point::new(0.0, -0.01)), Cell::new(51, 32));
    }
}
