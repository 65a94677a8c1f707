//! Waymo Open Motion Dataset scenarios as JSON: the format of the Nocturne
//! and GPUDrive simulators, gzipped or not.
//!
//! - **Top level**: `name`, `scenario_id` (newer files), `objects`, `roads`,
//!   and in the newest files `metadata.sdc_track_index` (an index into
//!   `objects`: the self-driving car, the ego). Without it the ego rule of
//!   [`super`] picks the egos.
//! - **Objects**: per-step `position` (a list of `{x, y}` or, in some files,
//!   `{x: [...], y: [...]}`), `heading`, `valid`; scalars `length`, `width`,
//!   `type` (`vehicle`, `pedestrian`, `cyclist`; others are left out), and
//!   `id` where the file has it (else the object's index). Invalid steps
//!   hold placeholders and are "not observed".
//! - **Headings**: GPUDrive writes radians, Nocturne degrees, and neither
//!   says which. The unit is the one under which the headings of moving
//!   vehicles agree with their velocities (Nocturne's headings are degrees);
//!   a file without a moving vehicle takes degrees when a heading exceeds 2π.
//! - **Map**: `lane` centre lines (direction of travel, width
//!   [`super::womd::DEFAULT_LANE_WIDTH_M`]), `crosswalk` polygons,
//!   `driveway` polygons (drivable), `road_edge` polylines bounding the road
//!   surface ([`super::road::surface`]).

use super::{road, Format, Recording};
use crate::data::world::{Class, State, WorldLane, WorldTrack};
use anyhow::{bail, Context, Result};
use serde_json::Value;
use std::path::Path;

/// Largest JSON scenario read (decompressed): the shared ones are under 12 MB.
pub const MAX_JSON_BYTES: u64 = 256 << 20;

/// Reads one scenario file.
pub fn read(path: &Path) -> Result<Recording> {
    let bytes = super::read_maybe_gz(path, MAX_JSON_BYTES)?;
    let stem = path
        .file_name()
        .map(|n| {
            n.to_string_lossy()
                .trim_end_matches(".gz")
                .trim_end_matches(".json")
                .to_string()
        })
        .unwrap_or_default();
    parse(&bytes, &stem, &path.display().to_string()).with_context(|| format!("{}", path.display()))
}

fn f32_of(v: &Value, field: &str) -> Result<f32> {
    let x = v.as_f64().with_context(|| format!("`{field}` is not a number"))? as f32;
    if !x.is_finite() {
        bail!("`{field}` is not a finite f32");
    }
    Ok(x)
}

/// `[x, y]` points of a list of `{x, y}` or of `{x: [...], y: [...]}`.
fn points(v: &Value, field: &str) -> Result<Vec<[f32; 2]>> {
    match v {
        Value::Array(items) => items
            .iter()
            .enumerate()
            .map(|(i, p)| {
                Ok([
                    f32_of(&p["x"], &format!("{field}[{i}].x"))?,
                    f32_of(&p["y"], &format!("{field}[{i}].y"))?,
                ])
            })
            .collect(),
        Value::Object(o) => {
            let xs = o
                .get("x")
                .and_then(Value::as_array)
                .with_context(|| format!("`{field}.x` is not a list"))?;
            let ys = o
                .get("y")
                .and_then(Value::as_array)
                .with_context(|| format!("`{field}.y` is not a list"))?;
            if xs.len() != ys.len() {
                bail!("`{field}` has {} x and {} y values", xs.len(), ys.len());
            }
            xs.iter()
                .zip(ys)
                .enumerate()
                .map(|(i, (x, y))| {
                    Ok([
                        f32_of(x, &format!("{field}.x[{i}]"))?,
                        f32_of(y, &format!("{field}.y[{i}]"))?,
                    ])
                })
                .collect()
        }
        _ => bail!("`{field}` is neither a list of points nor {{x: [...], y: [...]}}"),
    }
}

fn numbers(v: &Value, field: &str) -> Result<Vec<f32>> {
    v.as_array()
        .with_context(|| format!("`{field}` is not a list"))?
        .iter()
        .enumerate()
        .map(|(i, x)| f32_of(x, &format!("{field}[{i}]")))
        .collect()
}

/// Whether the headings are degrees (see the module docs), from
/// `(heading, vx, vy)` of moving vehicles and the largest |heading|.
pub fn headings_in_degrees(moving: &[(f32, f32, f32)], largest: f32) -> bool {
    if moving.is_empty() {
        return largest > std::f32::consts::TAU + 0.1;
    }
    let agreement = |scale: f32| -> f32 { moving.iter().map(|&(h, vx, vy)| (h * scale - vy.atan2(vx)).cos()).sum() };
    agreement(std::f32::consts::PI / 180.0) > agreement(1.0)
}

/// Parses a scenario's JSON; `stem` is the id when the file has none.
pub fn parse(bytes: &[u8], stem: &str, source: &str) -> Result<Recording> {
    let root: Value = serde_json::from_slice(bytes).context("not JSON")?;
    let objects = root["objects"]
        .as_array()
        .context("`objects` is missing or not a list")?;
    let roads = root["roads"].as_array().context("`roads` is missing or not a list")?;
    let scenario = root["scenario_id"]
        .as_str()
        .or_else(|| root["name"].as_str().map(|n| n.trim_end_matches(".json")))
        .filter(|s| !s.is_empty())
        .unwrap_or(stem)
        .to_string();
    let sdc = match &root["metadata"]["sdc_track_index"] {
        Value::Null => None,
        v => Some(v.as_u64().context("`metadata.sdc_track_index` is not an index")? as usize),
    };
    if let Some(i) = sdc.filter(|&i| i >= objects.len()) {
        bail!(
            "`metadata.sdc_track_index` is {i} but there are {} objects",
            objects.len()
        );
    }

    struct Raw {
        index: usize,
        id: i64,
        class: Class,
        length: f32,
        width: f32,
        positions: Vec<[f32; 2]>,
        headings: Vec<f32>,
        valid: Vec<bool>,
    }
    let mut raws = Vec::new();
    let mut moving = Vec::new();
    let mut largest = 0.0f32;
    for (index, o) in objects.iter().enumerate() {
        let field = |name: &str| format!("objects[{index}].{name}");
        let class = match o["type"]
            .as_str()
            .with_context(|| format!("`{}` is not a string", field("type")))?
        {
            "vehicle" => Class::Vehicle,
            "pedestrian" => Class::Pedestrian,
            "cyclist" => Class::Cyclist,
            _ if Some(index) == sdc => Class::Vehicle,
            _ => continue,
        };
        let positions = points(&o["position"], &field("position"))?;
        let headings = numbers(&o["heading"], &field("heading"))?;
        let valid: Vec<bool> = o["valid"]
            .as_array()
            .with_context(|| format!("`{}` is not a list", field("valid")))?
            .iter()
            .map(|v| v.as_bool().unwrap_or(false))
            .collect();
        if positions.len() != valid.len() || headings.len() != valid.len() {
            bail!(
                "objects[{index}]: {} positions, {} headings, {} valid flags",
                positions.len(),
                headings.len(),
                valid.len()
            );
        }
        let velocity = points(&o["velocity"], &field("velocity"))
            .ok()
            .filter(|v| v.len() == valid.len());
        for t in 0..valid.len() {
            if !valid[t] {
                continue;
            }
            largest = largest.max(headings[t].abs());
            if let (Class::Vehicle, Some(v)) = (class, velocity.as_ref()) {
                if v[t][0].hypot(v[t][1]) > 2.0 {
                    moving.push((headings[t], v[t][0], v[t][1]));
                }
            }
        }
        let id = o["id"].as_i64().unwrap_or(index as i64);
        raws.push(Raw {
            index,
            id,
            class,
            length: f32_of(&o["length"], &field("length"))?,
            width: f32_of(&o["width"], &field("width"))?,
            positions,
            headings,
            valid,
        });
    }
    let scale = if headings_in_degrees(&moving, largest) {
        std::f32::consts::PI / 180.0
    } else {
        1.0
    };
    let mut tracks = Vec::new();
    let mut recorded_ego = None;
    for r in raws {
        if !(r.length > 0.0 && r.width > 0.0) {
            if Some(r.index) == sdc {
                bail!(
                    "the self-driving car (objects[{}]) has size {} x {}",
                    r.index,
                    r.length,
                    r.width
                );
            }
            continue;
        }
        if Some(r.index) == sdc {
            recorded_ego = Some(tracks.len());
        }
        let states = (0..r.valid.len())
            .map(|t| {
                r.valid[t].then(|| State {
                    x: r.positions[t][0],
                    y: r.positions[t][1],
                    heading: eomap::geometry::wrap_angle(r.headings[t] * scale),
                })
            })
            .collect();
        tracks.push(WorldTrack {
            id: r.id,
            class: r.class,
            length: r.length,
            width: r.width,
            states,
            hidden: Vec::new(),
        });
    }

    let mut lanes = Vec::new();
    let (mut crosswalks, mut drivable, mut edges) = (Vec::new(), Vec::new(), Vec::new());
    for (i, road) in roads.iter().enumerate() {
        let kind = road["type"].as_str().unwrap_or("");
        let wanted = matches!(kind, "lane" | "crosswalk" | "driveway" | "road_edge");
        if !wanted {
            continue;
        }
        let pts = points(&road["geometry"], &format!("roads[{i}].geometry"))?;
        match kind {
            "lane" if pts.len() >= 2 => lanes.push(WorldLane {
                centre: pts,
                width: super::womd::DEFAULT_LANE_WIDTH_M,
                successors: vec![],
            }),
            "crosswalk" if pts.len() >= 3 => crosswalks.push(pts),
            "driveway" if pts.len() >= 3 => drivable.push(pts),
            "road_edge" if pts.len() >= 2 => edges.push(pts),
            _ => {}
        }
    }
    drivable.extend(road::surface(&lanes, &edges));
    Ok(Recording {
        dataset: "womd".into(),
        format: Format::WomdJson,
        scenario,
        source: source.to_string(),
        lanes,
        crosswalks,
        drivable,
        tracks,
        recorded_ego,
        interpolated: false,
        resampled_from_s: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_heading_unit_follows_the_velocities() {
        // A car driving north (velocity +y): 90° or π/2.
        assert!(headings_in_degrees(&[(90.0, 0.0, 10.0)], 90.0));
        let north = std::f32::consts::FRAC_PI_2;
        assert!(!headings_in_degrees(&[(north, 0.0, 10.0)], north));
        assert!(headings_in_degrees(&[], 12.0));
        assert!(!headings_in_degrees(&[], 3.0));
    }

    #[test]
    fn bad_fields_are_named() {
        let err = |text: &str| format!("{:#}", parse(text.as_bytes(), "s", "test").unwrap_err());
        assert!(err("[1]").contains("`objects`"));
        assert!(err(r#"{"objects": [], "roads": [], "metadata": {"sdc_track_index": 3}}"#).contains("sdc_track_index"));
        let obj = r#"{"objects": [{"type": "vehicle", "position": [{"x": 1, "y": "a"}], "heading": [0], "valid": [true], "length": 4, "width": 2}], "roads": []}"#;
        assert!(err(obj).contains("objects[0].position[0].y"), "{}", err(obj));
        let short = r#"{"objects": [{"type": "vehicle", "position": [{"x": 1, "y": 2}], "heading": [], "valid": [true], "length": 4, "width": 2}], "roads": []}"#;
        assert!(err(short).contains("1 positions, 0 headings"), "{}", err(short));
    }
}
