//! ScenarioNet (MetaDrive's unified scenario description) pickles: WOMD,
//! nuScenes and the other datasets ScenarioNet converts, read with
//! [`super::pickle`] (no Python).
//!
//! - **Top level**: `id`, `version`, `metadata` (`sdc_id`, `dataset`,
//!   `sample_rate` or `ts`, `scenario_id`), `tracks`, `map_features`. The
//!   legacy WOMD variant has no `metadata`: `sdc_track_index` and `ts` are at
//!   the top level.
//! - **Tracks** (id → `type`, `state`): `position` `[n, 2|3]`, `heading`
//!   `[n]` or `[n, 1]`, `valid` `[n]`, and `length`/`width` `[n, 1]` or
//!   `size` `[n, 3]` (the median over valid steps is the box). `VEHICLE`,
//!   `PEDESTRIAN`, `CYCLIST` are kept; cones, barriers and others left out.
//!   The track named by `sdc_id` is the ego; `valid` is what was observed.
//! - **Map**: `LANE_*` centre lines (bike lanes left out) with their
//!   `exit_lanes` (legacy: `exit`) as successors, and their `polygon` (nuScenes)
//!   as drivable area, the width then the polygon's area over its length;
//!   `ROAD_EDGE_*` polylines bound the road surface ([`super::road::surface`]);
//!   `CROSSWALK` polygons; `DRIVEWAY` polygons are drivable.
//! - **nuScenes**: other road users are 2 Hz keyframes interpolated to 10 Hz
//!   by the converter; the scenes are marked `interpolated`.
//! - **Time**: a step more than 1 ms off 0.1 s is resampled ([`super::resample`]).

use super::pickle::{Id, Pickle};
use super::{resample, road, Format, Recording};
use crate::data::world::{Class, State, WorldLane, WorldTrack};
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::Path;

/// Largest pickle read: the shared ones are under 5 MB.
pub const MAX_PICKLE_BYTES: u64 = 1 << 30;

/// Reads one scenario pickle.
pub fn read(path: &Path) -> Result<Recording> {
    let bytes = super::read_maybe_gz(path, MAX_PICKLE_BYTES)?;
    let stem = path
        .file_stem()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    parse(&bytes, &stem, &path.display().to_string()).with_context(|| format!("{}", path.display()))
}

fn polygon_area(poly: &[[f32; 2]]) -> f32 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f32>()
        .abs()
        / 2.0
}

fn line_length(line: &[[f32; 2]]) -> f32 {
    line.windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

/// Points `[x, y]` of an array of rows of 2 or more numbers.
fn xy(p: &Pickle, id: Id, what: &str) -> Result<Vec<[f32; 2]>> {
    let a = p.array(id).with_context(|| what.to_string())?;
    let width = match a.shape[..] {
        [_, w] if w >= 2 => w,
        [0] => return Ok(Vec::new()),
        _ => bail!("{what}: shape {:?}, not [n, 2] or [n, 3]", a.shape),
    };
    let pts: Vec<[f32; 2]> = a.data.chunks_exact(width).map(|r| [r[0] as f32, r[1] as f32]).collect();
    if pts.iter().flatten().any(|v| !v.is_finite()) {
        bail!("{what}: a point that is not finite");
    }
    Ok(pts)
}

/// One column per step: `[n]` or `[n, k]` (column `col`).
fn per_step(p: &Pickle, id: Id, col: usize, what: &str) -> Result<Vec<f64>> {
    let a = p.array(id).with_context(|| what.to_string())?;
    match a.shape[..] {
        [_] if col == 0 => Ok(a.data),
        [n, k] if col < k => Ok((0..n).map(|i| a.data[i * k + col]).collect()),
        _ => bail!("{what}: shape {:?} has no column {col}", a.shape),
    }
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// Parses a scenario pickle's bytes; `stem` names it when it has no id.
pub fn parse(bytes: &[u8], stem: &str, source: &str) -> Result<Recording> {
    let p = Pickle::parse(bytes).context("not a readable pickle")?;
    let root = p.root;
    let meta = p.field(root, "metadata");
    let get = |key: &str| meta.and_then(|m| p.field(m, key)).or_else(|| p.field(root, key));
    let scenario = get("scenario_id")
        .or_else(|| p.field(root, "id"))
        .and_then(|i| p.text(i))
        .unwrap_or_else(|| stem.to_string());
    let dataset = match get("dataset").and_then(|i| p.text(i)).as_deref() {
        Some("waymo") => "womd".to_string(),
        Some(d) => d.to_string(),
        None if get("sdc_track_index").is_some() => "womd".to_string(),
        None => "scenarionet".to_string(),
    };
    let sdc = get("sdc_id")
        .or_else(|| get("sdc_track_index"))
        .and_then(|i| p.text(i))
        .context("no `sdc_id` (metadata) or `sdc_track_index`: which track is the ego?")?;
    let dt = match get("sample_rate").and_then(|i| p.number(i)) {
        Some(dt) => dt,
        None => {
            let ts = get("ts").context("no `sample_rate` or `ts`: the time step is unknown")?;
            let ts = p.array(ts).context("`ts`")?.data;
            let gaps: Vec<f64> = ts.windows(2).map(|w| w[1] - w[0]).collect();
            median(gaps).context("`ts` has fewer than two times")?
        }
    };
    if !(dt > 0.0 && dt <= 1.0) {
        bail!("time step {dt} s is not a time step");
    }

    let tracks_id = p.field(root, "tracks").context("no `tracks`")?;
    let mut tracks = Vec::new();
    let mut ego = None;
    let mut longest = 0usize;
    let mut raw = Vec::new();
    for (key, t) in p.entries(tracks_id) {
        let what = |f: &str| format!("tracks[{key}].{f}");
        let kind = p.field(t, "type").and_then(|i| p.text(i)).unwrap_or_default();
        let class = match kind.as_str() {
            "VEHICLE" => Class::Vehicle,
            "PEDESTRIAN" => Class::Pedestrian,
            "CYCLIST" => Class::Cyclist,
            _ if key == sdc => Class::Vehicle,
            _ => continue,
        };
        let state = p.field(t, "state").with_context(|| what("state is missing"))?;
        let field = |f: &str| {
            p.field(state, f)
                .with_context(|| what(&format!("state.{f} is missing")))
        };
        let pos = xy(&p, field("position")?, &what("state.position"))?;
        let heading = per_step(&p, field("heading")?, 0, &what("state.heading"))?;
        let valid = per_step(&p, field("valid")?, 0, &what("state.valid"))?;
        let (length, width) = match p.field(state, "size") {
            Some(size) => (
                per_step(&p, size, 0, &what("state.size"))?,
                per_step(&p, size, 1, &what("state.size"))?,
            ),
            None => (
                per_step(&p, field("length")?, 0, &what("state.length"))?,
                per_step(&p, field("width")?, 0, &what("state.width"))?,
            ),
        };
        let n = valid.len();
        if [pos.len(), heading.len(), length.len(), width.len()]
            .iter()
            .any(|&m| m != n)
        {
            bail!(
                "tracks[{key}]: {} positions, {} headings, {} sizes for {n} valid flags",
                pos.len(),
                heading.len(),
                length.len()
            );
        }
        let on = |i: usize| valid[i] > 0.5 && heading[i].is_finite();
        let l = median((0..n).filter(|&i| on(i)).map(|i| length[i]).collect()).unwrap_or(0.0) as f32;
        let w = median((0..n).filter(|&i| on(i)).map(|i| width[i]).collect()).unwrap_or(0.0) as f32;
        if !(l > 0.0 && w > 0.0) {
            if key == sdc {
                bail!("the ego (track {key}) has no size");
            }
            continue;
        }
        let states: Vec<Option<State>> = (0..n)
            .map(|i| {
                on(i).then(|| State {
                    x: pos[i][0],
                    y: pos[i][1],
                    heading: eomap::geometry::wrap_angle(heading[i] as f32),
                })
            })
            .collect();
        longest = longest.max(n);
        let id = key.parse::<i64>().unwrap_or(-(raw.len() as i64) - 1);
        if key == sdc {
            ego = Some(raw.len());
        }
        raw.push((id, class, l, w, states));
    }
    let ego = ego.with_context(|| format!("the ego track `{sdc}` is not among the tracks"))?;
    // Time stamps stored as f32 put 10 Hz steps 99.95 ms apart: within a
    // millisecond of 0.1 s the steps are taken as they are.
    let resampled = (dt - 0.1).abs() > 1e-3;
    let steps = if resampled {
        (((longest.max(1) - 1) as f64 * dt) / 0.1 + 1e-6).floor() as usize + 1
    } else {
        longest
    };
    for (id, class, length, width, states) in raw {
        let states = if resampled {
            let times: Vec<f64> = (0..states.len()).map(|i| i as f64 * dt).collect();
            resample(&times, &states, 0.0, steps, dt)
        } else {
            states
        };
        tracks.push(WorldTrack {
            id,
            class,
            length,
            width,
            states,
            hidden: Vec::new(),
        });
    }

    let mut lanes = Vec::new();
    let mut ids: HashMap<String, usize> = HashMap::new();
    let mut exits = Vec::new();
    let (mut crosswalks, mut drivable, mut edges) = (Vec::new(), Vec::new(), Vec::new());
    let features = p.field(root, "map_features").context("no `map_features`")?;
    for (key, f) in p.entries(features) {
        let what = |s: &str| format!("map_features[{key}].{s}");
        let Some(kind) = p.field(f, "type").and_then(|i| match p.get(i) {
            super::pickle::Value::Str(s) => Some(s.clone()),
            _ => None,
        }) else {
            continue; // the legacy files hold a polygon whose type is itself
        };
        let polygon = match p.field(f, "polygon") {
            Some(id) => xy(&p, id, &what("polygon"))?,
            None => Vec::new(),
        };
        let polyline = match p.field(f, "polyline") {
            Some(id) => xy(&p, id, &what("polyline"))?,
            None => Vec::new(),
        };
        if kind.starts_with("LANE_") && kind != "LANE_BIKE_LANE" {
            if polyline.len() < 2 {
                continue;
            }
            let length = line_length(&polyline);
            let width = if polygon.len() >= 3 && length > 1.0 {
                (polygon_area(&polygon) / length).clamp(2.0, 6.0)
            } else {
                super::womd::DEFAULT_LANE_WIDTH_M
            };
            if polygon.len() >= 3 {
                drivable.push(polygon);
            }
            ids.insert(key.clone(), lanes.len());
            let exit = p.field(f, "exit_lanes").or_else(|| p.field(f, "exit"));
            exits.push(
                exit.map(|e| p.items(e).iter().filter_map(|&i| p.text(i)).collect::<Vec<_>>())
                    .unwrap_or_default(),
            );
            lanes.push(WorldLane {
                centre: polyline,
                width,
                successors: vec![],
            });
        } else if kind.starts_with("ROAD_EDGE") {
            if polyline.len() >= 2 {
                edges.push(polyline);
            }
        } else if kind == "CROSSWALK" {
            let poly = if polygon.len() >= 3 { polygon } else { polyline };
            if poly.len() >= 3 {
                crosswalks.push(poly);
            }
        } else if kind == "DRIVEWAY" {
            let poly = if polygon.len() >= 3 { polygon } else { polyline };
            if poly.len() >= 3 {
                drivable.push(poly);
            }
        }
    }
    for (lane, exit) in lanes.iter_mut().zip(exits) {
        lane.successors = exit.iter().filter_map(|e| ids.get(e).copied()).collect();
    }
    drivable.extend(road::surface(&lanes, &edges));
    Ok(Recording {
        interpolated: dataset == "nuscenes",
        dataset,
        format: Format::Scenarionet,
        scenario,
        source: source.to_string(),
        lanes,
        crosswalks,
        drivable,
        tracks,
        recorded_ego: Some(ego),
        resampled_from_s: resampled.then_some(dt as f32),
    })
}
