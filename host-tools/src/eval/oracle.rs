//! The seen-future oracle: how low MR could go at each aggressiveness for a
//! map that knew every seen vehicle's future exactly and, of the unseen
//! vehicles, only how often they arrive at each distance from the region's
//! edge.
//!
//! It is a yardstick, not a method: it reads the truth. Of a sample it is
//! told `E` on every cell outside the unseen mask `M` (what the map, the
//! present and the seen vehicles' futures put there), and on the cells of
//! `M` nothing: those it treats as free unless an unseen vehicle comes. It
//! does not know `M` either. For an unseen vehicle it has the arrival curve
//! `Pr(E_unseen ≤ j | d)`, counted on the calibration set, where `d` is the
//! cell's upstream distance along lanes to the region's edge
//! ([`inflow::upstream_distances`], in bins of [`BIN_M`]): what a model of
//! the visible scene could learn about traffic that has not entered yet.
//! Each cell's map is then the distributional head's decision
//! ([`eomap::ops::cdf_head`]): the step `k` in `0..=T` minimising `c_k + λ (C
//! − k)`, ties to the earliest, with `c_k = Pr(E ≤ k − 1)`, which is 1 from
//! the known step on. Past `λ = 1/30` it gives up cells it knows, as the
//! head would: a sure miss is then cheaper than their aggressiveness.
//!
//! Told more, the oracle of [`keys_by_rate`] also knows each simulated
//! scene's true vehicle arrival rate (written by the simulator into each
//! sample's shard metadata, [`Shard::vehicle_arrival_rate`]; in
//! [`RATE_BINS`] bins), which no map of the region can see and a model
//! could at best estimate from how busy the visible lanes are: its arrival
//! curve is counted per distance and rate. Where even it stays above a bar,
//! what is missing is when the traffic the simulator draws beyond the edge
//! arrives, which nothing in the region shows.
//!
//! What it says: if the oracle's frontier stays above a bar at a budget, a
//! network cannot reach that bar by predicting the seen vehicles better; it
//! would have to know more about the unseen ones than their lanes and the
//! calibration set's arrival rates. Two ways it is not a strict bound: a
//! cell of `M` that a seen vehicle reaches first counts as unknown to it
//! (so it misses cells a model could catch), and a model could read more
//! about unseen traffic from the scene than its distance to the edge (how
//! dense the visible traffic is, what hides behind a truck).

use crate::data::shard::Shard;
use crate::data::sim;
use crate::eval::inflow;
use eomap::geometry::{CELLS, T};
use rayon::prelude::*;

/// Width of a distance bin, metres.
pub const BIN_M: f32 = 1.0;
/// Distance bins: `0..DISTANCE_BINS − 1` for paths up to that many metres
/// (longer ones share the last), and one more for cells with no upstream
/// path ([`inflow::upstream_distances`]'s `None`).
pub const DISTANCE_BINS: usize = 64;
/// Keys of the arrival table: the distance bins and "no path".
pub const KEYS: usize = DISTANCE_BINS + 1;
/// Bins of a scene's vehicle arrival rate, equal widths over the
/// simulator's range ([`sim::VEHICLE_RATE`]).
pub const RATE_BINS: usize = 6;
/// Keys of the table told the rate: the distance keys of each rate bin.
pub const RATE_KEYS: usize = KEYS * RATE_BINS;

const C: f64 = T as f64 + 1.0;

/// A key of the arrival table: a distance bin, in [`keys_by_rate`] offset by
/// [`KEYS`] for each rate bin.
pub type Key = u16;

/// A cell's key in the arrival table.
pub fn key(distance: Option<f32>) -> Key {
    match distance {
        Some(d) if d.is_finite() && d >= 0.0 => ((d / BIN_M) as usize).min(DISTANCE_BINS - 1) as Key,
        _ => DISTANCE_BINS as Key,
    }
}

/// The bin of a vehicle arrival rate (rates outside the range join the end bins).
pub fn rate_bin(rate: f32) -> usize {
    let range = sim::VEHICLE_RATE;
    let share = (rate - range.start) / (range.end - range.start);
    if share.is_nan() {
        return 0;
    }
    ((share * RATE_BINS as f32).max(0.0) as usize).min(RATE_BINS - 1)
}

/// Every cell's key, for each sample of `data`.
pub fn keys(data: &Shard) -> Vec<Vec<Key>> {
    (0..data.len())
        .into_par_iter()
        .map(|i| inflow::upstream_distances(data.input(i)).into_iter().map(key).collect())
        .collect()
}

/// Every cell's key told its scene's vehicle arrival rate, [`RATE_KEYS`] in
/// all: `keys`, the data's distance keys from [`keys`], each offset by its
/// scene's rate bin. `None` when a sample's metadata holds no arrival rate
/// (recorded data has no rate to tell; shards written before the rate was).
pub fn keys_by_rate(data: &Shard, keys: &[Vec<Key>]) -> Option<Vec<Vec<Key>>> {
    let bins = (0..data.len())
        .map(|i| data.vehicle_arrival_rate(i).map(rate_bin))
        .collect::<Option<Vec<usize>>>()?;
    if bins.len() < data.len() || keys.len() != data.len() {
        return None;
    }
    let offset = |sample: &Vec<Key>, bin: usize| sample.iter().map(|&k| k + (KEYS * bin) as Key).collect();
    Some(keys.iter().zip(bins).map(|(sample, bin)| offset(sample, bin)).collect())
}

/// `Pr(E_unseen ≤ j | key)` for `j` in `0..T`: the share of decided cells
/// with that key that an unseen vehicle reaches by step `j`.
#[derive(Clone, Debug, PartialEq)]
pub struct ArrivalTable {
    /// Row per key, `T` cumulative shares each.
    pub by_key: Vec<[f64; T]>,
    /// Cells counted per key.
    pub cells: Vec<u64>,
}

/// The counts of an [`ArrivalTable`], added to as a set's samples stream
/// by ([`ArrivalCounts::add`]), so a table is counted on a set of any size.
#[derive(Clone, Debug, PartialEq)]
pub struct ArrivalCounts {
    /// Per key, per step: the cells an unseen vehicle reached by then.
    reached: Vec<[u64; T]>,
    /// Cells counted per key.
    cells: Vec<u64>,
}

impl ArrivalCounts {
    /// No cell counted yet, `rows` keys.
    pub fn new(rows: usize) -> Self {
        Self {
            reached: vec![[0u64; T]; rows],
            cells: vec![0u64; rows],
        }
    }

    /// Counts the samples of `data`, with `keys` from [`keys`] ([`KEYS`]
    /// rows) or [`keys_by_rate`] ([`RATE_KEYS`]).
    ///
    /// Over the decided cells ([`Shard::decided`]) that are not occupied
    /// now: each adds one to its key's count, and if it is in the unseen
    /// mask, one to every step from its `E` on. A key past the rows is not
    /// counted.
    pub fn add(&mut self, data: &Shard, keys: &[Vec<Key>]) {
        let (reached, cells) = (&mut self.reached, &mut self.cells);
        for (i, sample_keys) in keys.iter().enumerate().take(data.len()) {
            let decided = data.decided(i);
            let (eom, unseen) = (data.eom(i), data.unseen(i));
            for cell in 0..CELLS.min(sample_keys.len()).min(eom.len()) {
                let known = known_step(eom[cell], unseen[cell]);
                if !decided[cell] || known == 0 {
                    continue;
                }
                let k = sample_keys[cell] as usize;
                let (Some(count), Some(row)) = (cells.get_mut(k), reached.get_mut(k)) else {
                    continue;
                };
                *count += 1;
                if unseen[cell] != 0 {
                    for r in row.iter_mut().skip(eom[cell] as usize) {
                        *r += 1;
                    }
                }
            }
        }
    }

    /// The table of the counts so far.
    pub fn table(&self) -> ArrivalTable {
        let by_key = self
            .reached
            .iter()
            .zip(&self.cells)
            .map(|(r, &n)| r.map(|hits| if n == 0 { 0.0 } else { hits as f64 / n as f64 }))
            .collect();
        ArrivalTable {
            by_key,
            cells: self.cells.clone(),
        }
    }
}

impl ArrivalTable {
    /// The table of `rows` keys counted on all of `data` ([`ArrivalCounts::add`]).
    pub fn fit(data: &Shard, keys: &[Vec<Key>], rows: usize) -> Self {
        let mut counts = ArrivalCounts::new(rows);
        counts.add(data, keys);
        counts.table()
    }

    /// `Pr(E_unseen ≤ j)` at `key` (0 for a key past the table).
    pub fn arrival(&self, key: Key, j: usize) -> f64 {
        self.by_key
            .get(key as usize)
            .and_then(|row| row.get(j))
            .copied()
            .unwrap_or(0.0)
    }

    /// Every decision at trade-off `lambda`, for looking up cell by cell
    /// ([`Decisions::map`]): one [`decide`](Self::decide) per key and known
    /// step, where a map would make one per cell.
    pub fn decisions(&self, lambda: f64) -> Decisions {
        let row = |key: Key| -> [u8; T + 1] { std::array::from_fn(|known| self.decide(known as u8, key, lambda)) };
        let rows = self.by_key.len();
        Decisions {
            by_key: (0..rows).map(|key| row(key as Key)).collect(),
            // `arrival` is 0 past the table: what any such key decides.
            past_table: row(rows as Key),
        }
    }

    /// The step in `0..=T` minimising `c_k + λ (C − k)`, ties to the
    /// earliest: `c_k` is 1 past the known step `known` and the unseen
    /// arrival curve before it.
    pub fn decide(&self, known: u8, key: Key, lambda: f64) -> u8 {
        let (mut best, mut best_cost) = (0u8, lambda * C);
        for k in 1..=T {
            // `P = k` is late when `E ≤ k − 1`: sure once the known step is that early.
            let late = if k > known as usize {
                1.0
            } else {
                self.arrival(key, k - 1)
            };
            let cost = late + lambda * (C - k as f64);
            if cost < best_cost {
                (best, best_cost) = (k as u8, cost);
            }
        }
        best
    }
}

/// [`ArrivalTable::decide`] at one trade-off, for every key and known step.
#[derive(Clone, Debug, PartialEq)]
pub struct Decisions {
    /// Per key, the step decided for each known step `0..=T`.
    by_key: Vec<[u8; T + 1]>,
    /// The same for a key past the table.
    past_table: [u8; T + 1],
}

impl Decisions {
    /// The step decided for a cell of known step `known` (`T` and above:
    /// nothing known) and key `key`.
    pub fn get(&self, known: u8, key: Key) -> u8 {
        let row = self.by_key.get(key as usize).unwrap_or(&self.past_table);
        row[(known as usize).min(T)]
    }

    /// The oracle's map (U5F3 bits) of sample `i` of `data`, `keys` the
    /// sample's cell keys.
    pub fn map(&self, data: &Shard, i: usize, keys: &[Key]) -> Vec<u8> {
        let decided = data.decided(i);
        let (eom, unseen) = (data.eom(i), data.unseen(i));
        (0..CELLS)
            .map(
                |cell| match (decided.get(cell), eom.get(cell), unseen.get(cell), keys.get(cell)) {
                    (Some(true), Some(&e), Some(&m), Some(&k)) => 8 * self.get(known_step(e, m), k),
                    _ => 0,
                },
            )
            .collect()
    }
}

/// The step the oracle is told: `E` off the unseen mask, `T` (nothing known) on it.
fn known_step(eom: u8, unseen: u8) -> u8 {
    if unseen != 0 {
        T as u8
    } else {
        eom
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(rows: &[(Key, [f64; T])]) -> ArrivalTable {
        let mut t = ArrivalTable {
            by_key: vec![[0.0; T]; KEYS],
            cells: vec![0; KEYS],
        };
        for &(k, row) in rows {
            t.by_key[k as usize] = row;
        }
        t
    }

    /// A table of `rows` random monotone arrival curves (each step adding
    /// up to `most_step`) on random keys, the rest of the table empty.
    fn random_table(rng: &mut impl rand::Rng, rows: usize, most_step: f64) -> ArrivalTable {
        let rows: Vec<(Key, [f64; T])> = (0..rows)
            .map(|_| {
                let mut acc = 0.0f64;
                let row = std::array::from_fn(|_| {
                    acc = (acc + rng.random_range(0.0..most_step)).min(1.0);
                    acc
                });
                (rng.random_range(0..KEYS as Key), row)
            })
            .collect();
        table(&rows)
    }

    /// `n` samples whose every cell is drivable and free (`E = T`), off the lanes.
    fn open_ground(n: usize) -> Shard {
        use crate::data::shard::INPUT_LEN;
        let mut input = vec![0i8; n * INPUT_LEN];
        for sample in input.chunks_exact_mut(INPUT_LEN) {
            sample[eomap::channel::DRIVABLE * CELLS..][..CELLS].fill(127);
        }
        Shard {
            input,
            eom: vec![T as u8; n * CELLS],
            unseen: vec![0; n * CELLS],
            ids: (0..n).map(|i| format!("open@{i}")).collect(),
            ..Shard::default()
        }
    }

    #[test]
    fn the_table_counts_unseen_arrivals_among_cells_not_occupied_now() {
        let mut data = open_ground(2);
        // Sample 0: an unseen vehicle reaches cells 0..10 at step 5.
        for cell in 0..10 {
            data.eom[cell] = 5;
            data.unseen[cell] = 1;
        }
        // Sample 1: a seen vehicle reaches cell 0 at step 2 (not an arrival),
        // and cell 1 is occupied now (not counted at all).
        data.eom[CELLS] = 2;
        data.eom[CELLS + 1] = 0;
        let keys = keys(&data);
        assert!(
            keys.iter().flatten().all(|&k| k == DISTANCE_BINS as Key),
            "no lanes, no path"
        );
        let table = ArrivalTable::fit(&data, &keys, KEYS);
        let no_path = DISTANCE_BINS as Key;
        let counted = 2 * CELLS as u64 - 1;
        assert_eq!(table.cells[no_path as usize], counted);
        assert_eq!(table.cells.iter().sum::<u64>(), counted);
        assert_eq!(table.arrival(no_path, 4), 0.0);
        for j in 5..T {
            assert_eq!(table.arrival(no_path, j), 10.0 / counted as f64);
        }
        // The oracle knows sample 1's seen vehicle, and not sample 0's unseen one.
        let lambda = 1e-3;
        let map0 = table.decisions(lambda).map(&data, 0, &keys[0]);
        let map1 = table.decisions(lambda).map(&data, 1, &keys[1]);
        assert_eq!(map1[0], 2 * 8);
        assert_eq!(map1[1], 8 * table.decide(0, no_path, lambda));
        assert_eq!(map0[0], map0[20], "cells of the unseen vehicle look like any other");
    }

    #[test]
    fn keys_bin_distances_and_keep_no_path_apart() {
        assert_eq!(key(Some(0.0)), 0);
        assert_eq!(key(Some(12.7)), 12);
        assert_eq!(key(Some(1e4)), (DISTANCE_BINS - 1) as Key);
        assert_eq!(key(None), DISTANCE_BINS as Key);
        assert_eq!(key(Some(f32::NAN)), DISTANCE_BINS as Key);
        assert_eq!(key(Some(-1.0)), DISTANCE_BINS as Key);
    }

    #[test]
    fn rate_bins_split_the_simulators_range_evenly() {
        assert_eq!(rate_bin(crate::data::sim::VEHICLE_RATE.start), 0);
        assert_eq!(rate_bin(0.099), 0);
        assert_eq!(rate_bin(0.101), 1);
        assert_eq!(rate_bin(0.399), RATE_BINS - 1);
        for outside in [0.0, -1.0, 1.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN] {
            assert!(rate_bin(outside) < RATE_BINS, "{outside}");
        }
    }

    #[test]
    fn keys_by_rate_offset_each_samples_distances_by_its_rate_bin() {
        let mut data = open_ground(3);
        // Two samples of one scene (one rate), one of another, as the shard's metadata holds them.
        data.vehicle_arrival_rates = vec![Some(0.02), Some(0.3), Some(0.02)];
        let plain = keys(&data);
        let by_rate = keys_by_rate(&data, &plain).expect("simulated samples have rates");
        for (i, rate) in data.vehicle_arrival_rates.iter().enumerate() {
            let offset = (KEYS * rate_bin(rate.unwrap())) as Key;
            assert!(by_rate[i].iter().zip(&plain[i]).all(|(&r, &k)| r == k + offset));
            assert!(by_rate[i].iter().all(|&k| (k as usize) < RATE_KEYS));
        }
        assert_eq!(by_rate[0], by_rate[2], "one rate, one offset");
        assert_ne!(by_rate[0], by_rate[1], "{} and {}", rate_bin(0.02), rate_bin(0.3));
        data.vehicle_arrival_rates[1] = None;
        assert_eq!(
            keys_by_rate(&data, &plain),
            None,
            "a recorded sample has no rate to tell"
        );
        data.vehicle_arrival_rates.clear();
        assert_eq!(keys_by_rate(&data, &plain), None, "nor a shard without rates");
        data.vehicle_arrival_rates = vec![Some(0.02); 3];
        assert_eq!(keys_by_rate(&data, &plain[..2]), None, "keys of another set");
    }

    #[test]
    fn the_table_keeps_each_rate_bins_arrivals_apart() {
        let mut data = open_ground(2);
        for cell in 0..10 {
            data.eom[cell] = 5;
            data.unseen[cell] = 1;
        }
        let no_path = DISTANCE_BINS as Key;
        // Sample 0 in the densest bin, sample 1 in the lightest.
        let keys = vec![
            vec![no_path + (KEYS * (RATE_BINS - 1)) as Key; CELLS],
            vec![no_path; CELLS],
        ];
        let table = ArrivalTable::fit(&data, &keys, RATE_KEYS);
        assert_eq!(table.arrival(keys[0][0], 5), 10.0 / CELLS as f64);
        assert_eq!(table.arrival(no_path, 5), 0.0);
        // A table of distance keys only leaves the rate keys out.
        let short = ArrivalTable::fit(&data, &keys, KEYS);
        assert_eq!(short.cells.iter().sum::<u64>(), CELLS as u64);
    }

    /// The decision by its definition, written out apart from
    /// [`ArrivalTable::decide`]: every step's cost listed, the first of the
    /// lowest taken.
    fn by_definition(t: &ArrivalTable, known: u8, key: Key, lambda: f64) -> u8 {
        let late = |k: usize| match k {
            0 => 0.0,
            _ if k > known as usize => 1.0,
            _ => t.arrival(key, k - 1),
        };
        let costs: Vec<f64> = (0..=T).map(|k| late(k) + lambda * (C - k as f64)).collect();
        let lowest = costs.iter().copied().fold(f64::INFINITY, f64::min);
        costs.iter().position(|&c| c == lowest).unwrap_or(0) as u8
    }

    #[test]
    fn decisions_by_hand_and_by_definition() {
        // Key 0: no unseen vehicle before step 9, then one on half the cells.
        let half_from_9: [f64; T] = std::array::from_fn(|j| if j >= 9 { 0.5 } else { 0.0 });
        let t = table(&[(0, half_from_9)]);
        let nothing_known = T as u8;
        // `P = k` is late when `E <= k − 1`: step 9 is never late there, step 10 on half the cells.
        // λ = 0.01: step 9 costs 0 + 0.01 · 22 = 0.22, the free map 0.5 + 0.01: 9.
        assert_eq!(t.decide(nothing_known, 0, 0.01), 9);
        // λ = 0.03: 9 costs 0.66, the free map 0.53: free for the horizon.
        assert_eq!(t.decide(nothing_known, 0, 0.03), T as u8);
        // A seen vehicle there at step 4: never later than it at a small λ.
        assert_eq!(t.decide(4, 0, 0.001), 4);
        // A key no cell was counted on: nothing arrives, so only the known step binds.
        assert_eq!(t.decide(nothing_known, 3, 0.001), T as u8);
        assert_eq!(t.decide(7, 3, 0.001), 7);

        // Random tables, every key and known step, and whole maps through the lookup.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(38);
        let t = random_table(&mut rng, 12, 0.05);
        let mut data = open_ground(1);
        for cell in 0..CELLS {
            data.eom[cell] = rng.random_range(0..=T as u8);
            data.unseen[cell] = u8::from(rng.random_bool(0.2));
        }
        let keys: Vec<Key> = (0..CELLS).map(|_| rng.random_range(0..KEYS as Key + 2)).collect();
        for lambda in [2e-4, 1.9e-3, 0.01, 1.0 / 29.5, 0.07] {
            for key in 0..KEYS as Key + 2 {
                for known in 0..=T as u8 {
                    assert_eq!(
                        t.decide(known, key, lambda),
                        by_definition(&t, known, key, lambda),
                        "key {key}, known {known}, λ {lambda}"
                    );
                }
            }
            let map = t.decisions(lambda).map(&data, 0, &keys);
            for cell in 0..CELLS {
                let known = if data.unseen[cell] != 0 {
                    T as u8
                } else {
                    data.eom[cell]
                };
                let expected = 8 * by_definition(&t, known, keys[cell], lambda);
                assert_eq!(map[cell], expected, "cell {cell}, λ {lambda}");
            }
        }
    }

    #[test]
    fn looked_up_decisions_are_the_plain_decisions() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(15);
        // Random monotone arrival curves on a few keys; the rest of the table empty.
        let t = random_table(&mut rng, 8, 0.08);
        for lambda in [1e-4, 7e-4, 3e-3, 0.012, 1.0 / 30.5, 0.08] {
            let d = t.decisions(lambda);
            for key in 0..KEYS as Key + 3 {
                for known in 0..=T as u8 + 2 {
                    assert_eq!(
                        d.get(known, key),
                        t.decide(known, key, lambda),
                        "key {key}, known {known}, λ {lambda}"
                    );
                }
            }
        }
    }

    #[test]
    fn with_no_unseen_traffic_the_oracle_tells_the_truth() {
        let t = table(&[]);
        for lambda in [1e-4, 2e-3, 0.03] {
            for known in 0..=T as u8 {
                // Any step after the known one is a sure miss; any before costs
                // aggressiveness for nothing. The free map needs no miss.
                assert_eq!(t.decide(known, 0, lambda), known, "known {known}, lambda {lambda}");
            }
        }
    }

    #[test]
    fn a_likely_arrival_makes_the_cell_earlier_at_a_small_tradeoff_only() {
        // Half the cells at this distance see an unseen vehicle by step 10.
        let mut row = [0.0; T];
        for (j, r) in row.iter_mut().enumerate() {
            *r = if j >= 10 { 0.5 } else { 0.0 };
        }
        let t = table(&[(5, row)]);
        // Small λ: a miss costs more than 20 steps of aggressiveness; say step 10,
        // the latest that is late only if the vehicle comes before it.
        assert_eq!(t.decide(T as u8, 5, 1e-3), 10);
        // Large λ: 0.5 of a miss is cheaper than 20 steps (20 λ = 0.6); the cell stays free.
        assert_eq!(t.decide(T as u8, 5, 0.03), T as u8);
        // Never later than the known step, whatever the unseen curve says.
        assert_eq!(t.decide(4, 5, 0.03), 4);
        // Another key has no arrivals.
        assert_eq!(t.decide(T as u8, 6, 1e-3), T as u8);
    }
}
