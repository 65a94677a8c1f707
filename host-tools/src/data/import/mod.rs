//! Recorded traffic to world scenes: one module per source format, each
//! turning a file into a [`Recording`] (tracks at 10 Hz in a world frame,
//! the map, the recording vehicle if the source names one), and one rule
//! here that turns a recording into the [`WorldScene`]s `simulate` makes,
//! so samples, shards and rasters stay one path.
//!
//! | format | module | ego | seen | drivable area |
//! | --- | --- | --- | --- | --- |
//! | `womd-tfrecord` | [`womd`] | the SDC | `valid` | lane corridors |
//! | `womd-json` | [`womd_json`] | `metadata.sdc_track_index`, else the rule | `valid` | lanes, road edges, driveways |
//! | `scenarionet` | [`scenarionet`] | `sdc_id` / `sdc_track_index` | `valid` | lane polygons, road edges |
//! | `av2-sensor` | [`av2`] | the AV (its city pose) | `num_interior_pts > 0` | `drivable_areas` |
//! | `av2-forecasting` | [`av2`] | the AV (`track_id` `AV`) | tracked at the step | `drivable_areas` |
//! | `commonroad` | [`commonroad`] | the rule | line of sight | lanelets |
//!
//! **The ego rule** (sources that record no ego): every vehicle observed
//! through at least one whole window (2 s of history and 3 s of future) that
//! moves at least [`MIN_EGO_TRAVEL_M`] in it serves in turn, the longest
//! observed first (ties by id), at most `max_egos` per scenario. Such an
//! ego's sensors are not the recording's, so what it sees is decided by the
//! simulator's line-of-sight rule ([`crate::data::sim::hide_occluded`]):
//! a road user behind another, from that ego's centre, is not seen.
//!
//! A vehicle's box is never wider than long: where a source swaps the two
//! (ScenarioNet's nuScenes egos), they are swapped back.
//!
//! A source at another rate than 10 Hz is resampled (linear in position,
//! shortest way in heading; a step with no source sample within one source
//! step on either side is unobserved), and the origin says so.

pub mod av2;
pub mod commonroad;
pub mod pickle;
pub mod road;
pub mod scenarionet;
pub mod splits;
pub mod womd;
pub mod womd_json;

use crate::data::sim::hide_occluded;
use crate::data::world::{Class, Origin, State, WorldLane, WorldScene, WorldTrack};
use anyhow::{bail, Context, Result};
use eomap::geometry::{HISTORY_STEPS, T};
use std::path::{Path, PathBuf};

/// A vehicle serving as ego under the rule must move at least this far over
/// one window, metres: parked cars do not drive, and a planner is not asked
/// about them.
pub const MIN_EGO_TRAVEL_M: f32 = 5.0;

/// Egos per scenario under the rule, by default.
pub const DEFAULT_MAX_EGOS: usize = 8;

/// The source formats `eomap import` reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Format {
    /// Waymo Open Motion Dataset `Scenario` protobufs in TFRecord files.
    WomdTfrecord,
    /// WOMD scenarios as JSON (Nocturne, GPUDrive), gzipped or not.
    WomdJson,
    /// ScenarioNet / MetaDrive scenario pickles (WOMD, nuScenes, ...).
    Scenarionet,
    /// An Argoverse 2 sensor-dataset log directory.
    Av2Sensor,
    /// An Argoverse 2 motion-forecasting scenario (Parquet and its map).
    Av2Forecasting,
    /// A CommonRoad scenario (XML).
    Commonroad,
}

impl Format {
    /// Every format, in the order `--format` lists them.
    pub const ALL: [Format; 6] = [
        Self::WomdTfrecord,
        Self::WomdJson,
        Self::Scenarionet,
        Self::Av2Sensor,
        Self::Av2Forecasting,
        Self::Commonroad,
    ];

    /// The name on the command line and in sample metadata.
    pub fn name(self) -> &'static str {
        match self {
            Self::WomdTfrecord => "womd-tfrecord",
            Self::WomdJson => "womd-json",
            Self::Scenarionet => "scenarionet",
            Self::Av2Sensor => "av2-sensor",
            Self::Av2Forecasting => "av2-forecasting",
            Self::Commonroad => "commonroad",
        }
    }
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|f| f.name() == s).ok_or_else(|| {
            let names: Vec<&str> = Self::ALL.iter().map(|f| f.name()).collect();
            format!("unknown format `{s}`: one of auto, {}", names.join(", "))
        })
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Bytes read to tell a file's format.
const SNIFF_BYTES: usize = 512;

/// A file's bytes as a stream, through gzip when its first two bytes are
/// gzip's magic; and whether they were.
fn open_maybe_gz(path: &Path) -> Result<(Box<dyn std::io::Read>, bool)> {
    use std::io::Read;
    let open = || std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()));
    let mut head = [0u8; 2];
    let gz = open()?.read(&mut head).unwrap_or(0) == 2 && head == [0x1f, 0x8b];
    Ok(if gz {
        (Box::new(flate2::read::MultiGzDecoder::new(open()?)), true)
    } else {
        (Box::new(open()?), false)
    })
}

/// The first bytes of a file, through gzip when it is gzipped (a damaged
/// gzip stream still shows its first bytes, or nothing).
fn sniff(path: &Path) -> Result<Vec<u8>> {
    use std::io::Read;
    let (reader, gz) = open_maybe_gz(path)?;
    let mut head = Vec::new();
    let read = reader.take(SNIFF_BYTES as u64).read_to_end(&mut head);
    if !gz {
        read.with_context(|| format!("cannot read {}", path.display()))?;
    }
    Ok(head)
}

/// Reads a file whole, through gzip when it is gzipped, refusing more than
/// `limit` bytes (decompressed).
pub fn read_maybe_gz(path: &Path, limit: u64) -> Result<Vec<u8>> {
    use std::io::Read;
    let mut bytes = Vec::new();
    open_maybe_gz(path)?
        .0
        .take(limit + 1)
        .read_to_end(&mut bytes)
        .with_context(|| format!("{}: cannot read (a damaged gzip stream?)", path.display()))?;
    if bytes.len() as u64 > limit {
        bail!("{}: more than {limit} bytes, larger than any scenario", path.display());
    }
    Ok(bytes)
}

/// The format of a file or directory, from its contents (a directory: the
/// Argoverse 2 files it holds).
pub fn detect(path: &Path) -> Result<Format> {
    if path.is_dir() {
        if av2::sensor_annotations(path).is_some() {
            return Ok(Format::Av2Sensor);
        }
        if av2::forecasting_parquet(path).is_some() {
            return Ok(Format::Av2Forecasting);
        }
        bail!(
            "{}: a directory that is neither an Argoverse 2 sensor log (annotations.feather) nor a forecasting scenario (scenario_*.parquet)",
            path.display()
        );
    }
    let head = sniff(path)?;
    let text = String::from_utf8_lossy(&head);
    let text = text.trim_start_matches('\u{feff}').trim_start();
    if head.starts_with(b"PAR1") {
        Ok(Format::Av2Forecasting)
    } else if head.starts_with(b"ARROW1") {
        Ok(Format::Av2Sensor)
    } else if head.first() == Some(&0x80) && head.get(1).is_some_and(|&p| (2..=5).contains(&p)) {
        Ok(Format::Scenarionet)
    } else if text.starts_with('{') {
        Ok(Format::WomdJson)
    } else if text.starts_with("<?xml") || text.starts_with("<commonRoad") {
        Ok(Format::Commonroad)
    } else if head.len() >= 12
        && womd::masked_crc(&head[..8]) == u32::from_le_bytes([head[8], head[9], head[10], head[11]])
    {
        Ok(Format::WomdTfrecord)
    } else if head.is_empty() {
        bail!("{}: empty file", path.display())
    } else {
        let names: Vec<&str> = Format::ALL.iter().map(|f| f.name()).collect();
        bail!(
            "{}: not a format eomap imports ({}); name one with --format if the file is one",
            path.display(),
            names.join(", ")
        )
    }
}

/// The inputs of an import, each with its format: a directory that is an
/// Argoverse 2 log or scenario is one input, any other directory stands for
/// the files under it (sorted, hidden ones and map files left out). With
/// `format` given every input is read as that format.
pub fn inputs(paths: &[PathBuf], format: Option<Format>) -> Result<Vec<(PathBuf, Format)>> {
    let mut out = Vec::new();
    for path in paths {
        if !path.exists() {
            bail!("{}: no such file or directory", path.display());
        }
        let is_av2_dir =
            path.is_dir() && (av2::sensor_annotations(path).is_some() || av2::forecasting_parquet(path).is_some());
        if path.is_dir()
            && !is_av2_dir
            && format.is_none_or(|f| !matches!(f, Format::Av2Sensor | Format::Av2Forecasting))
        {
            let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
                .with_context(|| format!("cannot list {}", path.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| !p.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.')))
                .filter(|p| !is_side_file(p))
                .collect();
            entries.sort();
            if entries.is_empty() {
                bail!("{}: an empty directory", path.display());
            }
            out.extend(inputs(&entries, format)?);
            continue;
        }
        let f = match format {
            Some(f) => f,
            None => detect(path)?,
        };
        // A sensor-log file stands for its log directory.
        let path = match f {
            Format::Av2Sensor | Format::Av2Forecasting if path.is_file() => {
                path.parent().map(Path::to_path_buf).unwrap_or_else(|| path.clone())
            }
            _ => path.clone(),
        };
        if !out.iter().any(|(p, _)| *p == path) {
            out.push((path, f));
        }
    }
    Ok(out)
}

/// Files read as part of another input (maps, calibration, notes), never on their own.
fn is_side_file(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    name.starts_with("log_map_archive")
        || name.ends_with(".md")
        || name.ends_with(".tsv")
        || name.ends_with(".txt")
        || name == "calibration"
        || name == "map"
}

/// Options of an import that shape the scenes.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Egos per scenario under the ego rule.
    pub max_egos: usize,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            max_egos: DEFAULT_MAX_EGOS,
        }
    }
}

/// The scenes of one input, a scenario at a time (memory: one scenario).
pub fn scenes(path: &Path, format: Format, options: Options) -> Result<Box<dyn Iterator<Item = Result<WorldScene>>>> {
    let path = path.to_path_buf();
    let recordings: Box<dyn Iterator<Item = Result<Recording>>> = match format {
        Format::WomdTfrecord => {
            // The TFRecord reader already makes world scenes (the SDC is the ego).
            let it = womd::scenarios(&path)?;
            return Ok(Box::new(it.map(move |scene| {
                let mut scene = scene?;
                let ego_id = scene
                    .tracks
                    .get(scene.ego)
                    .map(|t| t.id.to_string())
                    .unwrap_or_default();
                scene.origin = Some(Origin {
                    dataset: "womd".into(),
                    format: Format::WomdTfrecord.name().into(),
                    scenario: scene.id.clone(),
                    ego: ego_id,
                    ego_rule: "recorded".into(),
                    interpolated: false,
                    resampled_from_s: None,
                });
                Ok(scene)
            })));
        }
        // Read when the import reaches the file, not before: memory is one scenario.
        Format::WomdJson => Box::new(std::iter::once_with(move || womd_json::read(&path))),
        Format::Scenarionet => Box::new(std::iter::once_with(move || scenarionet::read(&path))),
        Format::Av2Sensor => Box::new(std::iter::once_with(move || av2::read_sensor_log(&path))),
        Format::Av2Forecasting => Box::new(std::iter::once_with(move || av2::read_forecasting(&path))),
        Format::Commonroad => Box::new(std::iter::once_with(move || commonroad::read(&path))),
    };
    Ok(Box::new(recordings.flat_map(move |r| {
        let scenes = r.and_then(|r| r.into_scenes(options));
        let scenes: Vec<Result<WorldScene>> = match scenes {
            Ok(s) => s.into_iter().map(Ok).collect(),
            Err(e) => vec![Err(e)],
        };
        scenes.into_iter()
    })))
}

/// Present steps of a recorded scene with 2 s of history and 3 s of future
/// inside it (a 91-step WOMD scenario: 20 to 60).
pub fn present_range(scene: &WorldScene) -> std::ops::RangeInclusive<usize> {
    HISTORY_STEPS..=scene.steps().saturating_sub(T + 1)
}

/// Every `stride`-th step of [`present_range`].
pub fn present_steps(scene: &WorldScene, stride: usize) -> impl Iterator<Item = usize> {
    present_range(scene).step_by(stride.max(1))
}

/// One recorded scenario, as a source module reads it.
#[derive(Clone, Debug)]
pub struct Recording {
    /// Dataset name (`womd`, `nuscenes`, `av2`, `ngsim`, `ind`, ...).
    pub dataset: String,
    /// The format it was read from.
    pub format: Format,
    /// The scenario's id in its dataset.
    pub scenario: String,
    /// The file it came from (errors, provenance).
    pub source: String,
    /// Lanes, direction of travel.
    pub lanes: Vec<WorldLane>,
    /// Crosswalk polygons.
    pub crosswalks: Vec<Vec<[f32; 2]>>,
    /// Drivable polygons beyond the lane corridors.
    pub drivable: Vec<Vec<[f32; 2]>>,
    /// Every road user at 10 Hz, the recording vehicle's track included.
    pub tracks: Vec<WorldTrack>,
    /// The recording vehicle's index in `tracks`, where the source names one.
    pub recorded_ego: Option<usize>,
    /// Other road users' states are interpolated between keyframes.
    pub interpolated: bool,
    /// The source's time step when it was not 0.1 s.
    pub resampled_from_s: Option<f32>,
}

impl Recording {
    /// The scenes of this recording: one with the recording vehicle as ego,
    /// or one per ego the rule picks (each with its own line of sight).
    pub fn into_scenes(mut self, options: Options) -> Result<Vec<WorldScene>> {
        // A vehicle is never wider than long: a swapped pair (ScenarioNet's
        // nuScenes egos are 1.73 m long and 4.08 m wide) is swapped back.
        for t in self
            .tracks
            .iter_mut()
            .filter(|t| t.class == Class::Vehicle && t.width > t.length)
        {
            std::mem::swap(&mut t.length, &mut t.width);
        }
        let origin = |ego: &WorldTrack, rule: String| Origin {
            dataset: self.dataset.clone(),
            format: self.format.name().into(),
            scenario: self.scenario.clone(),
            ego: ego.id.to_string(),
            ego_rule: rule,
            interpolated: self.interpolated,
            resampled_from_s: self.resampled_from_s,
        };
        let base = WorldScene {
            vehicle_arrival_rate: None,
            id: String::new(),
            source: self.source.clone(),
            lanes: self.lanes.clone(),
            crosswalks: self.crosswalks.clone(),
            drivable: self.drivable.clone(),
            tracks: self.tracks.clone(),
            ego: 0,
            origin: None,
        };
        let scenes = match self.recorded_ego {
            Some(ego) => {
                let track = self
                    .tracks
                    .get(ego)
                    .with_context(|| format!("{}: the recording vehicle's track is missing", self.source))?;
                vec![WorldScene {
                    id: format!("{}-{}", self.dataset, self.scenario),
                    ego,
                    origin: Some(origin(track, "recorded".into())),
                    ..base
                }]
            }
            None => {
                let candidates = ego_candidates(&self.tracks, options.max_egos);
                let n = candidates.len();
                candidates
                    .into_iter()
                    .enumerate()
                    .map(|(k, ego)| {
                        let track = &self.tracks[ego];
                        let mut scene = WorldScene {
                            id: format!("{}-{}-ego{}", self.dataset, self.scenario, track.id),
                            ego,
                            origin: Some(origin(track, format!("candidate {} of {n}", k + 1))),
                            ..base.clone()
                        };
                        hide_occluded(&mut scene);
                        scene
                    })
                    .collect()
            }
        };
        for scene in &scenes {
            scene
                .validate()
                .with_context(|| format!("{}: scenario {}", self.source, self.scenario))?;
        }
        Ok(scenes)
    }
}

/// The longest run of consecutive observed states: (start, length).
fn longest_run(track: &WorldTrack) -> (usize, usize) {
    let (mut best, mut start) = ((0, 0), None);
    for (i, s) in track.states.iter().chain(std::iter::once(&None)).enumerate() {
        match (s, start) {
            (Some(_), None) => start = Some(i),
            (None, Some(s0)) => {
                if i - s0 > best.1 {
                    best = (s0, i - s0);
                }
                start = None;
            }
            _ => {}
        }
    }
    best
}

/// The tracks the ego rule picks (see the module docs), best first.
pub fn ego_candidates(tracks: &[WorldTrack], max_egos: usize) -> Vec<usize> {
    let window = HISTORY_STEPS + T + 1;
    let mut picked: Vec<(usize, i64, usize)> = tracks
        .iter()
        .enumerate()
        .filter(|(_, t)| t.class == Class::Vehicle)
        .filter_map(|(i, t)| {
            let (start, len) = longest_run(t);
            if len < window {
                return None;
            }
            // Moves at least MIN_EGO_TRAVEL_M over some window of the run.
            let at = |k: usize| t.at(k).map(|s| (s.x, s.y));
            let moves = (start..=start + len - window).any(|k| match (at(k), at(k + window - 1)) {
                (Some(a), Some(b)) => (a.0 - b.0).hypot(a.1 - b.1) >= MIN_EGO_TRAVEL_M,
                _ => false,
            });
            moves.then_some((len, t.id, i))
        })
        .collect();
    picked.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    picked.into_iter().take(max_egos).map(|(_, _, i)| i).collect()
}

/// States sampled at `times` (seconds, increasing) resampled to 0.1 s steps
/// from `start`: linear between the two source samples around each step,
/// heading the shorter way round; unobserved where a source sample within
/// `max_gap` seconds is missing on either side.
pub fn resample(times: &[f64], states: &[Option<State>], start: f64, steps: usize, max_gap: f64) -> Vec<Option<State>> {
    let mut out = Vec::with_capacity(steps);
    let mut j = 0usize;
    for k in 0..steps {
        let t = start + k as f64 * 0.1;
        while j + 1 < times.len() && times[j + 1] <= t + 1e-6 {
            j += 1;
        }
        let state = (|| {
            let (t0, s0) = (*times.get(j)?, (*states.get(j)?)?);
            if (t - t0).abs() <= 1e-6 {
                return Some(s0);
            }
            let (t1, s1) = (*times.get(j + 1)?, (*states.get(j + 1)?)?);
            if t < t0 || t > t1 || t1 - t0 > max_gap + 1e-6 {
                return None;
            }
            let w = ((t - t0) / (t1 - t0)) as f32;
            let dh = eomap::geometry::wrap_angle(s1.heading - s0.heading);
            Some(State {
                x: s0.x + w * (s1.x - s0.x),
                y: s0.y + w * (s1.y - s0.y),
                heading: eomap::geometry::wrap_angle(s0.heading + w * dh),
            })
        })();
        out.push(state);
    }
    out
}

/// Parses `text` as a number for field `field`, for the XML and CSV-like readers.
pub fn number(text: &str, field: &str) -> Result<f64> {
    let v: f64 = text
        .trim()
        .parse()
        .with_context(|| format!("{field}: `{}` is not a number", text.trim()))?;
    if !v.is_finite() {
        bail!("{field}: {v} is not finite");
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(x: f32, heading: f32) -> Option<State> {
        Some(State { x, y: 0.0, heading })
    }

    #[test]
    fn resampling_interpolates_and_leaves_gaps_unobserved() {
        // 25 Hz: 0, 0.04, ..., 0.2 s; x = 10 m/s.
        let times: Vec<f64> = (0..6).map(|i| i as f64 * 0.04).collect();
        let states: Vec<Option<State>> = (0..6).map(|i| s(0.4 * i as f32, 0.0)).collect();
        let out = resample(&times, &states, 0.0, 3, 0.04);
        assert_eq!(out[0], s(0.0, 0.0));
        assert!((out[1].unwrap().x - 1.0).abs() < 1e-5);
        assert!((out[2].unwrap().x - 2.0).abs() < 1e-5);
        // Past the last sample, or across a gap: unobserved.
        let out = resample(&times, &states, 0.0, 4, 0.04);
        assert_eq!(out[3], None);
        let mut gap = states.clone();
        gap[2] = None;
        gap[3] = None;
        assert_eq!(resample(&times, &gap, 0.0, 2, 0.04)[1], None);
        // Headings go the short way across ±π.
        let h = resample(&[0.0, 0.2], &[s(0.0, 3.0), s(0.0, -3.0)], 0.0, 2, 0.2)[1].unwrap();
        assert!(h.heading.abs() > 3.1, "{}", h.heading);
    }

    fn vehicle(id: i64, states: Vec<Option<State>>) -> WorldTrack {
        WorldTrack {
            id,
            class: Class::Vehicle,
            length: 4.5,
            width: 2.0,
            states,
            hidden: vec![],
        }
    }

    #[test]
    fn the_ego_rule_takes_moving_vehicles_observed_through_a_window() {
        let moving = |n: usize| (0..n).map(|i| s(i as f32, 0.0)).collect::<Vec<_>>();
        let tracks = vec![
            vehicle(7, moving(60)),
            vehicle(3, vec![s(0.0, 0.0); 60]), // parked
            vehicle(5, moving(50)),            // too short for a window
            vehicle(1, moving(60)),
            vehicle(9, moving(80)),
        ];
        assert_eq!(ego_candidates(&tracks, 8), vec![4, 3, 0]);
        assert_eq!(ego_candidates(&tracks, 2), vec![4, 3]);
    }

    #[test]
    fn formats_are_named_and_parsed() {
        for f in Format::ALL {
            assert_eq!(f.name().parse::<Format>(), Ok(f));
        }
        assert!("nuscenes".parse::<Format>().unwrap_err().contains("womd-json"));
    }
}
