//! How far the int8 kernel's maps are from the float model's: the one
//! measure `quantize` optimises and `eval` / `check` report and hold to
//! [`Tolerances`].

use crate::data::shard::Shard;
use crate::eval::metrics::Row;
use eomap::geometry::CELLS;

/// Cell-level agreement of int8 with float maps (U5F3 codes, 8 per step).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Agreement {
    cells: u64,
    later: u64,
    abs_diff_codes: u64,
}

impl Agreement {
    /// Adds the cells of one sample (or several, laid end to end); returns
    /// how many of them int8 puts later than float.
    pub fn add(&mut self, float: &[u8], int8: &[u8]) -> u64 {
        let mut later = 0;
        for (&f, &q) in float.iter().zip(int8) {
            later += u64::from(q > f);
            self.abs_diff_codes += u64::from(q.abs_diff(f));
            self.cells += 1;
        }
        self.later += later;
        later
    }

    /// The agreement of sample-by-sample maps.
    pub fn of(float: &[Vec<u8>], int8: &[Vec<u8>]) -> Self {
        let mut a = Self::default();
        for (f, q) in float.iter().zip(int8) {
            a.add(f, q);
        }
        a
    }

    /// Share of cells where int8 is later than float, %.
    pub fn later_percent(&self) -> f64 {
        100.0 * self.later as f64 / self.cells.max(1) as f64
    }

    /// Mean |int8 − float|, steps.
    pub fn mean_diff_steps(&self) -> f64 {
        self.abs_diff_codes as f64 / 8.0 / self.cells.max(1) as f64
    }
}

/// Tolerances of `eomap check`.
#[derive(Clone, Copy, Debug)]
pub struct Tolerances {
    /// Largest |MR(int8) - MR(float)|, percentage points.
    pub max_dmr: f64,
    /// Largest |UR_α(int8) - UR_α(float)|, points, for each α.
    pub max_dur: f64,
    /// Largest share of cells where int8 is later than float, %.
    pub max_later: f64,
}

/// Prints how int8 differs from float; `false` when outside `tol`.
pub fn report(data: &Shard, float: (&Row, &[u8]), int8: (&Row, &[u8]), tol: Option<Tolerances>) -> bool {
    let (a, b) = (float.0, int8.0);
    let d = [b.mr - a.mr, b.ur_03 - a.ur_03, b.ur_05 - a.ur_05, b.ur_07 - a.ur_07];
    println!(
        "int8 - float: MR {:+.3} points, UR0.3 {:+.2}, UR0.5 {:+.2}, UR0.7 {:+.2}, aggressiveness {:+.3}",
        d[0],
        d[1],
        d[2],
        d[3],
        b.aggressiveness - a.aggressiveness
    );
    let mut cells = Agreement::default();
    let mut worst: Vec<(u64, usize)> = float
        .1
        .chunks(CELLS)
        .zip(int8.1.chunks(CELLS))
        .enumerate()
        .map(|(i, (f, q))| (cells.add(f, q), i))
        .collect();
    let later_pct = cells.later_percent();
    println!("int8 later than float on {later_pct:.3}% of cells");
    worst.sort_by(|x, y| y.cmp(x));
    println!("worst samples (cells where int8 is later than float):");
    for (n, i) in worst.iter().take(5) {
        println!("  {n:>5}  {}", data.ids[*i]);
    }
    let Some(tol) = tol else { return true };
    let ok = d[0].abs() <= tol.max_dmr && d[1..].iter().all(|x| x.abs() <= tol.max_dur) && later_pct <= tol.max_later;
    println!(
        "{}: |dMR| <= {} points, |dUR| <= {} points, int8 later on <= {}% of cells",
        if ok { "PASS" } else { "FAIL" },
        tol.max_dmr,
        tol.max_dur,
        tol.max_later
    );
    ok
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn later_and_mean_difference_count_every_cell() {
        let float = vec![vec![8u8, 16, 0, 240], vec![1, 1, 1, 1]];
        let int8 = vec![vec![9u8, 8, 0, 240], vec![1, 1, 1, 9]];
        let a = Agreement::of(&float, &int8);
        assert_eq!(a.later_percent(), 100.0 * 2.0 / 8.0);
        assert_eq!(a.mean_diff_steps(), (1.0 + 8.0 + 8.0) / 8.0 / 8.0);
    }
}
