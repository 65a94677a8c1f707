//! Argoverse 2: sensor-dataset logs (Arrow IPC `.feather` files) and
//! motion-forecasting scenarios (Parquet), each with its vector map (JSON).
//!
//! **Sensor log** (a directory): `annotations.feather` (or
//! `annotations_with_ego.feather`) holds one 3D box per object and lidar
//! sweep: `timestamp_ns`, `track_uuid`, `category`, `length_m`, `width_m`,
//! rotation `qw qx qy qz` and translation `tx_m ty_m` in the ego frame at
//! that sweep, and `num_interior_pts`, the lidar returns inside the box.
//! `city_SE3_egovehicle.feather` holds the ego's pose in the city frame per
//! timestamp. Boxes are moved to the city frame with the ego pose of their
//! sweep. Sweeps come at 10 Hz (99.5 to 100.2 ms apart): step `k` is the
//! sweep at `round((t - t0) / 0.1 s)`. The AV is the ego (its box from the
//! `EGO_VEHICLE` rows where the file has them, else [`AV_SIZE_M`]). A box
//! with `num_interior_pts == 0` was not seen by the lidar at that sweep: the
//! object is there (the annotators placed it) but hidden from the car.
//!
//! **Forecasting scenario** (a directory or its `.parquet`): one row per
//! track and step, `track_id`, `object_type`, `timestep`, `position_x/y`,
//! `heading`; the AV (`track_id` `AV`) is the ego. Boxes are not given:
//! each type has a documented size ([`forecasting_size`]). `observed`
//! marks the 5 s history of the benchmark, not visibility, and is not used.
//!
//! **Map** (`log_map_archive_*.json`): `lane_segments` become lanes (the
//! `centerline` where given, else the mean of the left and right
//! boundaries; width the median gap between them; bike lanes left out),
//! `drivable_areas` the drivable polygons, `pedestrian_crossings` (two
//! edges) the crosswalks.

use super::commonroad::lane_between;
use super::{Format, Recording};
use crate::data::world::{Class, State, WorldLane, WorldTrack};
use anyhow::{bail, Context, Result};
use arrow_array::{Array, RecordBatch};
use arrow_schema::DataType;
use serde_json::Value;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The AV's box where the log has no `EGO_VEHICLE` rows: Argoverse 2's Ford
/// Fusion Hybrid, length and width in metres.
pub const AV_SIZE_M: [f32; 2] = [4.87, 1.85];

/// Largest map or table file read.
pub const MAX_FILE_BYTES: u64 = 512 << 20;

/// A log directory's annotations file, if it is a sensor log.
pub fn sensor_annotations(dir: &Path) -> Option<PathBuf> {
    ["annotations.feather", "annotations_with_ego.feather"]
        .iter()
        .map(|n| dir.join(n))
        .find(|p| p.is_file())
}

/// A scenario directory's Parquet file, if it is a forecasting scenario.
pub fn forecasting_parquet(dir: &Path) -> Option<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
        .collect();
    found.sort();
    found.into_iter().next()
}

/// The one `log_map_archive_*.json` in `dir` (or in `dir/map`).
fn map_file(dir: &Path) -> Result<PathBuf> {
    for d in [dir.join("map"), dir.to_path_buf()] {
        if let Ok(entries) = std::fs::read_dir(&d) {
            let mut maps: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name().is_some_and(|n| {
                        n.to_string_lossy().starts_with("log_map_archive") && n.to_string_lossy().ends_with(".json")
                    })
                })
                .collect();
            maps.sort();
            if let Some(m) = maps.into_iter().next() {
                return Ok(m);
            }
        }
    }
    bail!(
        "{}: no map (log_map_archive_*.json) in it or in its map/ folder",
        dir.display()
    )
}

/// A table's columns by name, every batch concatenated.
struct Table {
    batches: Vec<RecordBatch>,
    what: String,
}

impl Table {
    fn rows(&self) -> usize {
        self.batches.iter().map(RecordBatch::num_rows).sum()
    }

    fn column(&self, name: &str, to: &DataType) -> Result<Vec<arrow_array::ArrayRef>> {
        self.batches
            .iter()
            .map(|b| {
                let col = b
                    .column_by_name(name)
                    .with_context(|| format!("{}: no column `{name}`", self.what))?;
                arrow_cast::cast(col, to)
                    .with_context(|| format!("{}: column `{name}` is {}, not a {to}", self.what, col.data_type()))
            })
            .collect()
    }

    /// A numeric column as `T`, cast from whatever the file stores; a null
    /// or (for floats) a non-finite value is an error naming the row.
    fn numbers<T: arrow_array::ArrowPrimitiveType>(
        &self,
        name: &str,
        finite: impl Fn(T::Native) -> bool,
    ) -> Result<Vec<T::Native>> {
        let mut out = Vec::with_capacity(self.rows());
        for col in self.column(name, &T::DATA_TYPE)? {
            let a = col
                .as_any()
                .downcast_ref::<arrow_array::PrimitiveArray<T>>()
                .context("a cast that did not give its type")?;
            for i in 0..a.len() {
                if a.is_null(i) || !finite(a.value(i)) {
                    bail!("{}: column `{name}` row {} is null or not finite", self.what, out.len());
                }
                out.push(a.value(i));
            }
        }
        Ok(out)
    }

    fn f64s(&self, name: &str) -> Result<Vec<f64>> {
        self.numbers::<arrow_array::types::Float64Type>(name, f64::is_finite)
    }

    fn i64s(&self, name: &str) -> Result<Vec<i64>> {
        self.numbers::<arrow_array::types::Int64Type>(name, |_| true)
    }

    fn strings(&self, name: &str) -> Result<Vec<String>> {
        let mut out = Vec::with_capacity(self.rows());
        for col in self.column(name, &DataType::Utf8)? {
            let a = col
                .as_any()
                .downcast_ref::<arrow_array::StringArray>()
                .context("a cast that did not give strings")?;
            for i in 0..a.len() {
                out.push(if a.is_null(i) {
                    String::new()
                } else {
                    a.value(i).to_string()
                });
            }
        }
        Ok(out)
    }
}

fn read_feather(path: &Path) -> Result<Table> {
    let size = std::fs::metadata(path)
        .with_context(|| format!("cannot read {}", path.display()))?
        .len();
    if size > MAX_FILE_BYTES {
        bail!("{}: {size} bytes, more than any log file", path.display());
    }
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let reader = arrow_ipc::reader::FileReader::try_new(file, None)
        .with_context(|| format!("{}: not an Arrow IPC (feather) file", path.display()))?;
    let batches = reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .with_context(|| format!("{}: a damaged record batch", path.display()))?;
    Ok(Table {
        batches,
        what: path.display().to_string(),
    })
}

fn read_parquet(path: &Path) -> Result<Table> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .with_context(|| format!("{}: not a Parquet file", path.display()))?
        .build()
        .with_context(|| format!("{}: not a readable Parquet file", path.display()))?;
    let batches = reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .with_context(|| format!("{}: a damaged row group", path.display()))?;
    Ok(Table {
        batches,
        what: path.display().to_string(),
    })
}

/// A unit quaternion `[w, x, y, z]`.
type Quat = [f64; 4];

fn quat_mul(a: Quat, b: Quat) -> Quat {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

fn rotate(q: Quat, v: [f64; 3]) -> [f64; 3] {
    let p = quat_mul(quat_mul(q, [0.0, v[0], v[1], v[2]]), [q[0], -q[1], -q[2], -q[3]]);
    [p[1], p[2], p[3]]
}

/// Heading (yaw about +z) of a rotation.
pub fn yaw(q: Quat) -> f64 {
    (2.0 * (q[0] * q[3] + q[1] * q[2])).atan2(1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]))
}

fn class_of_category(category: &str) -> Option<Class> {
    match category {
        "REGULAR_VEHICLE"
        | "LARGE_VEHICLE"
        | "BUS"
        | "BOX_TRUCK"
        | "TRUCK"
        | "TRUCK_CAB"
        | "VEHICULAR_TRAILER"
        | "SCHOOL_BUS"
        | "ARTICULATED_BUS"
        | "MOTORCYCLE"
        | "RAILED_VEHICLE"
        | "MESSAGE_BOARD_TRAILER" => Some(Class::Vehicle),
        "BICYCLE" | "BICYCLIST" | "WHEELED_RIDER" => Some(Class::Cyclist),
        "PEDESTRIAN" | "STROLLER" | "WHEELCHAIR" | "WHEELED_DEVICE" | "OFFICIAL_SIGNALER" => Some(Class::Pedestrian),
        _ => None,
    }
}

/// Box (length, width) and class of a forecasting `object_type`; `None`
/// for static, background and unknown objects.
pub fn forecasting_size(object_type: &str) -> Option<(Class, [f32; 2])> {
    match object_type {
        "vehicle" => Some((Class::Vehicle, [4.5, 2.0])),
        "bus" => Some((Class::Vehicle, [12.0, 2.6])),
        "motorcyclist" => Some((Class::Vehicle, [2.2, 0.8])),
        "cyclist" | "riderless_bicycle" => Some((Class::Cyclist, [1.8, 0.7])),
        "pedestrian" => Some((Class::Pedestrian, [0.7, 0.7])),
        _ => None,
    }
}

fn xy_list(v: &Value, what: &str) -> Result<Vec<[f32; 2]>> {
    v.as_array()
        .with_context(|| format!("{what} is not a list of points"))?
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let x = p["x"].as_f64().map(|x| x as f32).filter(|x| x.is_finite());
            let y = p["y"].as_f64().map(|y| y as f32).filter(|y| y.is_finite());
            match (x, y) {
                (Some(x), Some(y)) => Ok([x, y]),
                _ => bail!("{what}[{i}] is not a point {{x, y}}"),
            }
        })
        .collect()
}

/// The map: lanes, crosswalks, drivable areas.
#[allow(clippy::type_complexity)]
fn read_map(path: &Path) -> Result<(Vec<WorldLane>, Vec<Vec<[f32; 2]>>, Vec<Vec<[f32; 2]>>)> {
    let bytes = crate::io::read_bounded(path, MAX_FILE_BYTES, "map")?;
    let map: Value = serde_json::from_slice(&bytes).with_context(|| format!("{}: not JSON", path.display()))?;
    let what = |s: String| format!("{}: {s}", path.display());
    let entries = |key: &str| -> Result<Vec<(String, Value)>> {
        match &map[key] {
            Value::Object(o) => Ok(o.iter().map(|(k, v)| (k.clone(), v.clone())).collect()),
            Value::Array(a) => Ok(a.iter().enumerate().map(|(i, v)| (i.to_string(), v.clone())).collect()),
            Value::Null => Ok(Vec::new()),
            _ => bail!("{}", what(format!("`{key}` is neither an object nor a list"))),
        }
    };
    let mut lanes = Vec::new();
    let mut ids: HashMap<i64, usize> = HashMap::new();
    let mut successors = Vec::new();
    for (key, seg) in entries("lane_segments")? {
        if seg["lane_type"].as_str() == Some("BIKE") {
            continue;
        }
        let field = |f: &str| what(format!("lane_segments[{key}].{f}"));
        let left = xy_list(&seg["left_lane_boundary"], &field("left_lane_boundary"))?;
        let right = xy_list(&seg["right_lane_boundary"], &field("right_lane_boundary"))?;
        let Some(mut lane) = lane_between(&left, &right) else {
            continue;
        };
        if !seg["centerline"].is_null() {
            let centre = xy_list(&seg["centerline"], &field("centerline"))?;
            if centre.len() >= 2 {
                lane.centre = centre;
            }
        }
        if let Some(id) = seg["id"].as_i64() {
            ids.insert(id, lanes.len());
        }
        successors.push(
            seg["successors"]
                .as_array()
                .map(|s| s.iter().filter_map(Value::as_i64).collect::<Vec<_>>())
                .unwrap_or_default(),
        );
        lanes.push(lane);
    }
    for (lane, next) in lanes.iter_mut().zip(successors) {
        lane.successors = next.iter().filter_map(|s| ids.get(s).copied()).collect();
    }
    let mut drivable = Vec::new();
    for (key, area) in entries("drivable_areas")? {
        let poly = xy_list(
            &area["area_boundary"],
            &what(format!("drivable_areas[{key}].area_boundary")),
        )?;
        if poly.len() >= 3 {
            drivable.push(poly);
        }
    }
    let mut crosswalks = Vec::new();
    for (key, cw) in entries("pedestrian_crossings")? {
        let e1 = xy_list(&cw["edge1"], &what(format!("pedestrian_crossings[{key}].edge1")))?;
        let e2 = xy_list(&cw["edge2"], &what(format!("pedestrian_crossings[{key}].edge2")))?;
        if let ([a, b], [c, d]) = (&e1[..], &e2[..]) {
            crosswalks.push(vec![*a, *b, *d, *c]);
        }
    }
    Ok((lanes, crosswalks, drivable))
}

/// The step index of each timestamp at 10 Hz from the first.
fn steps_of(timestamps: &[i64], what: &str) -> Result<HashMap<i64, usize>> {
    let mut unique: Vec<i64> = timestamps.to_vec();
    unique.sort_unstable();
    unique.dedup();
    let Some(&first) = unique.first() else {
        bail!("{what}: no rows");
    };
    let mut gaps: Vec<i64> = unique.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_unstable();
    if let Some(&median) = gaps.get(gaps.len() / 2) {
        if !(90_000_000..=110_000_000).contains(&median) {
            bail!("{what}: sweeps {:.1} ms apart, not 10 Hz", median as f64 / 1e6);
        }
    }
    let mut out = HashMap::new();
    for &t in &unique {
        let step = ((t - first) as f64 / 1e8).round();
        if !(0.0..1e6).contains(&step) {
            bail!("{what}: timestamp {t} is far from the first");
        }
        out.insert(t, step as usize);
    }
    Ok(out)
}

/// Reads a sensor log directory (or the directory of a file in it).
pub fn read_sensor_log(dir: &Path) -> Result<Recording> {
    let annotations = sensor_annotations(dir).with_context(|| format!("{}: no annotations.feather", dir.display()))?;
    let log = dir
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let boxes = read_feather(&annotations)?;
    let poses = read_feather(&dir.join("city_SE3_egovehicle.feather"))?;
    let (lanes, crosswalks, drivable) = read_map(&map_file(dir)?)?;

    let pose_time = poses.i64s("timestamp_ns")?;
    let [pw, px, py, pz, ptx, pty, ptz] = ["qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m"].map(|c| poses.f64s(c));
    let (pw, px, py, pz, ptx, pty, ptz) = (pw?, px?, py?, pz?, ptx?, pty?, ptz?);
    let pose_at: HashMap<i64, (Quat, [f64; 3])> = (0..pose_time.len())
        .map(|i| (pose_time[i], ([pw[i], px[i], py[i], pz[i]], [ptx[i], pty[i], ptz[i]])))
        .collect();

    let what = annotations.display().to_string();
    let time = boxes.i64s("timestamp_ns")?;
    let uuid = boxes.strings("track_uuid")?;
    let category = boxes.strings("category")?;
    let [length, width, qw, qx, qy, qz, tx, ty, tz] =
        ["length_m", "width_m", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m"].map(|c| boxes.f64s(c));
    let (length, width, qw, qx, qy, qz, tx, ty, tz) = (length?, width?, qw?, qx?, qy?, qz?, tx?, ty?, tz?);
    let points = boxes.i64s("num_interior_pts")?;
    let steps = steps_of(&time, &what)?;
    let n_steps = steps.values().max().map_or(0, |m| m + 1);

    let mut ego_size = None;
    let mut index: HashMap<&str, usize> = HashMap::new();
    let mut tracks: Vec<WorldTrack> = Vec::new();
    let mut sizes: Vec<Vec<(f32, f32)>> = Vec::new();
    for i in 0..time.len() {
        if category[i] == "EGO_VEHICLE" {
            ego_size = Some([length[i] as f32, width[i] as f32]);
            continue;
        }
        let Some(class) = class_of_category(&category[i]) else {
            continue;
        };
        let Some(&(eq, et)) = pose_at.get(&time[i]) else {
            bail!("{what}: row {i}: no ego pose at timestamp {}", time[i]);
        };
        let k = steps[&time[i]];
        let q = [qw[i], qx[i], qy[i], qz[i]];
        let p = rotate(eq, [tx[i], ty[i], tz[i]]);
        let state = State {
            x: (et[0] + p[0]) as f32,
            y: (et[1] + p[1]) as f32,
            heading: yaw(quat_mul(eq, q)) as f32,
        };
        let t = *index.entry(uuid[i].as_str()).or_insert_with(|| {
            tracks.push(WorldTrack {
                id: tracks.len() as i64 + 1,
                class,
                length: 0.0,
                width: 0.0,
                states: vec![None; n_steps],
                hidden: vec![false; n_steps],
            });
            sizes.push(Vec::new());
            tracks.len() - 1
        });
        tracks[t].states[k] = Some(state);
        tracks[t].hidden[k] = points[i] == 0;
        sizes[t].push((length[i] as f32, width[i] as f32));
    }
    for (track, mut s) in tracks.iter_mut().zip(sizes) {
        // One box per track: the median annotated size.
        s.sort_by(|a, b| (a.0 * a.1).total_cmp(&(b.0 * b.1)));
        let (l, w) = s[s.len() / 2];
        track.length = l;
        track.width = w;
        if !track.hidden.contains(&true) {
            track.hidden.clear();
        }
    }
    tracks.retain(|t| t.length > 0.0 && t.width > 0.0);
    let mut ego_states = vec![None; n_steps];
    for (&t, &k) in &steps {
        // A sweep of only skipped rows may have no pose: the ego is unobserved there.
        let Some(&(q, p)) = pose_at.get(&t) else { continue };
        ego_states[k] = Some(State {
            x: p[0] as f32,
            y: p[1] as f32,
            heading: yaw(q) as f32,
        });
    }
    let [el, ew] = ego_size.unwrap_or(AV_SIZE_M);
    tracks.push(WorldTrack {
        id: 0,
        class: Class::Vehicle,
        length: el,
        width: ew,
        states: ego_states,
        hidden: Vec::new(),
    });
    Ok(Recording {
        dataset: "av2".into(),
        format: Format::Av2Sensor,
        scenario: log,
        source: dir.display().to_string(),
        lanes,
        crosswalks,
        drivable,
        recorded_ego: Some(tracks.len() - 1),
        tracks,
        interpolated: false,
        resampled_from_s: None,
    })
}

/// Reads a forecasting scenario: its directory, or its Parquet file.
pub fn read_forecasting(path: &Path) -> Result<Recording> {
    let (dir, parquet) = if path.is_dir() {
        let p = forecasting_parquet(path).with_context(|| format!("{}: no scenario_*.parquet", path.display()))?;
        (path.to_path_buf(), p)
    } else {
        (
            path.parent().map(Path::to_path_buf).unwrap_or_default(),
            path.to_path_buf(),
        )
    };
    let table = read_parquet(&parquet)?;
    let what = parquet.display().to_string();
    let (lanes, crosswalks, drivable) = read_map(&map_file(&dir)?)?;
    let track_id = table.strings("track_id")?;
    let object_type = table.strings("object_type")?;
    let timestep = table.i64s("timestep")?;
    let (x, y, heading) = (
        table.f64s("position_x")?,
        table.f64s("position_y")?,
        table.f64s("heading")?,
    );
    let scenario = table
        .strings("scenario_id")
        .ok()
        .and_then(|s| s.into_iter().next())
        .unwrap_or_else(|| {
            dir.file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default()
        });
    let n_steps = match timestep.iter().max() {
        Some(&m) if (0..100_000).contains(&m) && timestep.iter().all(|&t| t >= 0) => m as usize + 1,
        _ => bail!("{what}: `timestep` values out of range"),
    };
    let mut index: HashMap<&str, usize> = HashMap::new();
    let mut tracks: Vec<WorldTrack> = Vec::new();
    let mut ego = None;
    for i in 0..track_id.len() {
        let is_av = track_id[i] == "AV";
        let Some((class, [l, w])) = forecasting_size(&object_type[i]).or(is_av.then_some((Class::Vehicle, AV_SIZE_M)))
        else {
            continue;
        };
        let t = *index.entry(track_id[i].as_str()).or_insert_with(|| {
            let id = track_id[i]
                .parse::<i64>()
                .unwrap_or(if is_av { 0 } else { -(tracks.len() as i64) - 1 });
            tracks.push(WorldTrack {
                id,
                class,
                length: if is_av { AV_SIZE_M[0] } else { l },
                width: if is_av { AV_SIZE_M[1] } else { w },
                states: vec![None; n_steps],
                hidden: Vec::new(),
            });
            tracks.len() - 1
        });
        if is_av {
            ego = Some(t);
        }
        tracks[t].states[timestep[i] as usize] = Some(State {
            x: x[i] as f32,
            y: y[i] as f32,
            heading: eomap::geometry::wrap_angle(heading[i] as f32),
        });
    }
    let ego = ego.with_context(|| format!("{what}: no `AV` track"))?;
    Ok(Recording {
        dataset: "av2".into(),
        format: Format::Av2Forecasting,
        scenario,
        source: parquet.display().to_string(),
        lanes,
        crosswalks,
        drivable,
        tracks,
        recorded_ego: Some(ego),
        interpolated: false,
        resampled_from_s: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_in_the_ego_frame_moves_to_the_city_frame() {
        // Ego at (100, 50) facing +y (yaw 90°); a box 10 m ahead facing the ego's +x.
        let half = std::f64::consts::FRAC_PI_4;
        let ego: Quat = [half.cos(), 0.0, 0.0, half.sin()];
        let p = rotate(ego, [10.0, 0.0, 0.0]);
        assert!((p[0]).abs() < 1e-9 && (p[1] - 10.0).abs() < 1e-9);
        assert!((yaw(quat_mul(ego, [1.0, 0.0, 0.0, 0.0])) - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
    }

    #[test]
    fn sweeps_map_to_steps() {
        let t = [0, 99_600_000, 200_100_000, 400_000_000];
        let s = steps_of(&t, "test").unwrap();
        assert_eq!([s[&0], s[&99_600_000], s[&200_100_000], s[&400_000_000]], [0, 1, 2, 4]);
        assert!(format!("{:#}", steps_of(&[0, 40_000_000, 80_000_000], "test").unwrap_err()).contains("not 10 Hz"));
    }
}
