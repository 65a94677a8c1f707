//! Value parsers of the command-line flags: the `Args` structs of
//! [`crate::cli`] and [`crate::float::train::TrainConfig`] share them, so a
//! flag that takes a count or a share refuses the same values everywhere.

/// A count of at least 1 (0 would train, calibrate or draw nothing and still write).
pub fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(format!("not a count: {e}")),
    }
}

/// Samples per shard: 1 to `shard::MAX_SHARD_SAMPLES`.
pub fn shard_size(s: &str) -> Result<usize, String> {
    let n = at_least_one(s)?;
    let max = crate::data::shard::MAX_SHARD_SAMPLES;
    if n > max {
        return Err(format!("at most {max} samples per shard"));
    }
    Ok(n)
}

/// A finite share in percent, 0 to 100 (a tolerance or a target).
pub fn share_percent(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if !v.is_finite() || !(0.0..=100.0).contains(&v) {
        return Err(format!("must be a finite share in 0..=100 %, not {s}"));
    }
    Ok(v)
}

/// A learning rate: finite, above 0, at most 1.
pub fn learning_rate(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if !v.is_finite() || v <= 0.0 || v > 1.0 {
        return Err(format!("must be in (0, 1], not {s}"));
    }
    Ok(v)
}

/// A loss weight: finite and not negative (0 leaves the term out).
pub fn weight(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if !v.is_finite() || v < 0.0 {
        return Err(format!("must be finite and at least 0, not {s}"));
    }
    Ok(v)
}

/// A sharpness: finite and above 0.
pub fn positive_weight(s: &str) -> Result<f64, String> {
    let v = weight(s)?;
    if v == 0.0 {
        return Err("must be above 0".into());
    }
    Ok(v)
}

/// A range headroom: a finite factor from 1 to 4.
pub fn range_headroom(s: &str) -> Result<f32, String> {
    let v: f32 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if !v.is_finite() || !(1.0..=4.0).contains(&v) {
        return Err(format!("must be a factor in 1..=4, not {s}"));
    }
    Ok(v)
}
