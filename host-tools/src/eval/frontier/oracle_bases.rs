//! The seen-future oracles' bases: their arrival tables counted on a
//! calibration set, their decisions at each trade-off tried.

use super::Base;
use crate::data::shard::Shard;
use crate::eval::oracle::{self, ArrivalTable};

/// The seen-future oracles' bases on the calibration and validation sets,
/// their arrival tables counted on `calib`, moved along by `lambdas`.
pub struct OracleBases {
    /// Told the unseen vehicles' arrival by distance to the edge.
    pub plain: (Base, Base),
    /// Told each scene's arrival rate too ([`oracle::keys_by_rate`]);
    /// `None` unless both sets are simulated.
    pub by_rate: Option<(Base, Base)>,
}

/// Both oracles' bases, the sets' distance keys computed once for both.
pub fn oracle_bases(calib: &Shard, val: &Shard, lambdas: &[f64]) -> OracleBases {
    let mut tables = OracleTables::default();
    tables.add(calib);
    let decisions = tables.decisions(lambdas);
    let (c, c_rate) = decisions.bases(calib);
    let (v, v_rate) = decisions.bases(val);
    OracleBases {
        plain: (c, v),
        by_rate: c_rate.zip(v_rate),
    }
}

/// The oracles' arrival tables, counted on a calibration set chunk by chunk
/// ([`OracleTables::add`]): by distance, and by distance and arrival rate
/// while every sample so far names its simulated scene.
#[derive(Clone, Debug)]
pub struct OracleTables {
    plain: oracle::ArrivalCounts,
    by_rate: Option<oracle::ArrivalCounts>,
}

impl Default for OracleTables {
    fn default() -> Self {
        Self {
            plain: oracle::ArrivalCounts::new(oracle::KEYS),
            by_rate: Some(oracle::ArrivalCounts::new(oracle::RATE_KEYS)),
        }
    }
}

impl OracleTables {
    /// Counts the samples of `chunk`.
    pub fn add(&mut self, chunk: &Shard) {
        let keys = oracle::keys(chunk);
        self.plain.add(chunk, &keys);
        let by_rate = oracle::keys_by_rate(chunk, &keys);
        self.by_rate = self.by_rate.take().zip(by_rate).map(|(mut counts, rate_keys)| {
            counts.add(chunk, &rate_keys);
            counts
        });
    }

    /// Every decision of both tables at each of `lambdas`.
    pub fn decisions(&self, lambdas: &[f64]) -> OracleDecisions {
        let at = |table: ArrivalTable| lambdas.iter().map(|&l| (l, table.decisions(l))).collect();
        OracleDecisions {
            plain: at(self.plain.table()),
            by_rate: self.by_rate.as_ref().map(|c| at(c.table())),
        }
    }
}

/// The oracles' decisions at each trade-off tried ([`OracleTables::decisions`]).
#[derive(Clone, Debug)]
pub struct OracleDecisions {
    plain: Vec<(f64, oracle::Decisions)>,
    by_rate: Option<Vec<(f64, oracle::Decisions)>>,
}

impl OracleDecisions {
    /// Whether the calibration set told the arrival rate (all of it simulated).
    pub fn has_rate(&self) -> bool {
        self.by_rate.is_some()
    }

    /// The rate oracle's base of no sample: its knobs, for a chunk it cannot read.
    pub fn no_samples(&self) -> Base {
        Base::Oracle {
            keys: Vec::new(),
            decisions: self.by_rate.clone().unwrap_or_else(|| self.plain.clone()),
        }
    }

    /// Both oracles' bases on `chunk`: the rate's `None` when it was not
    /// counted or a sample of `chunk` names no simulated scene.
    pub fn bases(&self, chunk: &Shard) -> (Base, Option<Base>) {
        let keys = oracle::keys(chunk);
        let by_rate = self
            .by_rate
            .as_ref()
            .zip(oracle::keys_by_rate(chunk, &keys))
            .map(|(decisions, keys)| Base::Oracle {
                keys,
                decisions: decisions.clone(),
            });
        let plain = Base::Oracle {
            keys,
            decisions: self.plain.clone(),
        };
        (plain, by_rate)
    }
}
