//! Waymo Open Motion Dataset `Scenario` records (TFRecord files) to world scenes.
//!
//! - **TFRecord framing**: `u64 length`, `u32 masked CRC-32C(length)`, data,
//!   `u32 masked CRC-32C(data)`; both checksums are verified for every record
//!   and a mismatch names the file and the record.
//! - **Protobuf**: decoded with `prost` from the field numbers of the public
//!   schema (no generated code; unknown fields are skipped).
//! - **Conversion**: lane centre lines become lanes (direction of travel from
//!   the polyline order, successors from `exit_lanes`, width
//!   [`DEFAULT_LANE_WIDTH_M`] since the boundaries only name road lines);
//!   bike lanes are left out. The drivable area is the lane corridors, the
//!   driveway polygons, and the road surface between the lanes and the road
//!   edges ([`super::road::surface`]), as for WOMD's JSON files. Crosswalks are kept.
//!   Tracks keep their class (vehicle, pedestrian, cyclist; "other" is left
//!   out), their box from the current time step (or the first valid one), and
//!   their validity per step: an invalid state is "not observed". The
//!   self-driving car is the ego.

use crate::data::world::{Class, State, WorldLane, WorldScene, WorldTrack};
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::Path;

/// Lane width used for every WOMD lane, metres (Waymo's lane centres carry no width).
pub const DEFAULT_LANE_WIDTH_M: f32 = 3.8;

/// Protobuf messages, by field number.
pub mod proto {
    /// A point of a map polyline.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct MapPoint {
        /// x, metres.
        #[prost(double, optional, tag = "1")]
        pub x: Option<f64>,
        /// y, metres.
        #[prost(double, optional, tag = "2")]
        pub y: Option<f64>,
    }

    /// A lane centre line.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct LaneCenter {
        /// 1 freeway, 2 surface street, 3 bike lane.
        #[prost(int32, optional, tag = "2")]
        pub r#type: Option<i32>,
        /// Centre points in the direction of travel.
        #[prost(message, repeated, tag = "8")]
        pub polyline: Vec<MapPoint>,
        /// Lanes a vehicle may continue into.
        #[prost(int64, repeated, tag = "10")]
        pub exit_lanes: Vec<i64>,
    }

    /// A road line or edge.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Line {
        /// Points.
        #[prost(message, repeated, tag = "2")]
        pub polyline: Vec<MapPoint>,
    }

    /// A crosswalk, speed bump or driveway.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Area {
        /// Polygon.
        #[prost(message, repeated, tag = "1")]
        pub polygon: Vec<MapPoint>,
    }

    /// A map feature (one of its kinds is set).
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct MapFeature {
        /// Identifier.
        #[prost(int64, optional, tag = "1")]
        pub id: Option<i64>,
        /// Lane centre.
        #[prost(message, optional, tag = "3")]
        pub lane: Option<LaneCenter>,
        /// Road edge.
        #[prost(message, optional, tag = "5")]
        pub road_edge: Option<Line>,
        /// Crosswalk.
        #[prost(message, optional, tag = "8")]
        pub crosswalk: Option<Area>,
        /// Driveway (an entrance to a parking lot or a drive).
        #[prost(message, optional, tag = "10")]
        pub driveway: Option<Area>,
    }

    /// An object's state at one time stamp.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct ObjectState {
        /// Centre x.
        #[prost(double, optional, tag = "2")]
        pub center_x: Option<f64>,
        /// Centre y.
        #[prost(double, optional, tag = "3")]
        pub center_y: Option<f64>,
        /// Box length.
        #[prost(float, optional, tag = "5")]
        pub length: Option<f32>,
        /// Box width.
        #[prost(float, optional, tag = "6")]
        pub width: Option<f32>,
        /// Heading, radians.
        #[prost(float, optional, tag = "8")]
        pub heading: Option<f32>,
        /// Observed at this time stamp.
        #[prost(bool, optional, tag = "11")]
        pub valid: Option<bool>,
    }

    /// One object's track.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Track {
        /// Identifier.
        #[prost(int32, optional, tag = "1")]
        pub id: Option<i32>,
        /// 1 vehicle, 2 pedestrian, 3 cyclist, 4 other.
        #[prost(int32, optional, tag = "2")]
        pub object_type: Option<i32>,
        /// One state per time stamp.
        #[prost(message, repeated, tag = "3")]
        pub states: Vec<ObjectState>,
    }

    /// A whole scenario.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Scenario {
        /// Time stamps, seconds.
        #[prost(double, repeated, packed = "false", tag = "1")]
        pub timestamps_seconds: Vec<f64>,
        /// Tracks.
        #[prost(message, repeated, tag = "2")]
        pub tracks: Vec<Track>,
        /// Identifier.
        #[prost(string, optional, tag = "5")]
        pub scenario_id: Option<String>,
        /// Index of the self-driving car's track.
        #[prost(int32, optional, tag = "6")]
        pub sdc_track_index: Option<i32>,
        /// Map.
        #[prost(message, repeated, tag = "8")]
        pub map_features: Vec<MapFeature>,
        /// Index of "now" in the time stamps.
        #[prost(int32, optional, tag = "10")]
        pub current_time_index: Option<i32>,
    }
}

const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// TFRecord's masked CRC-32C.
pub fn masked_crc(bytes: &[u8]) -> u32 {
    let c = CRC32C.checksum(bytes);
    c.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Largest TFRecord record read: a WOMD `Scenario` is 1-3 MB; a length past
/// this is damage, refused before anything of that size is allocated.
pub const MAX_RECORD_BYTES: u64 = 256 << 20;

/// The records of a TFRecord stream, one at a time, checksums verified;
/// errors name the record and its byte offset. Memory is one record, never
/// the file.
pub struct Records<R> {
    reader: R,
    index: usize,
    at: u64,
    failed: bool,
}

impl<R: std::io::Read> Records<R> {
    /// Records read from `reader`.
    pub fn new(reader: R) -> Self {
        Self {
            reader,
            index: 0,
            at: 0,
            failed: false,
        }
    }

    fn next_record(&mut self) -> Result<Option<Vec<u8>>> {
        let (n, at) = (self.index, self.at);
        let mut header = [0u8; 12];
        let got = read_up_to(&mut self.reader, &mut header)?;
        if got == 0 {
            return Ok(None);
        }
        if got < header.len() {
            bail!("record {n}: truncated header at byte {at}");
        }
        let len_bytes = &header[..8];
        let stored = u32::from_le_bytes([header[8], header[9], header[10], header[11]]);
        if masked_crc(len_bytes) != stored {
            bail!("record {n}: length checksum mismatch at byte {at} (not a TFRecord file, or corrupted)");
        }
        let len = u64::from_le_bytes([
            len_bytes[0],
            len_bytes[1],
            len_bytes[2],
            len_bytes[3],
            len_bytes[4],
            len_bytes[5],
            len_bytes[6],
            len_bytes[7],
        ]);
        if len > MAX_RECORD_BYTES {
            bail!("record {n}: {len} bytes announced, more than any scenario ({MAX_RECORD_BYTES} at most)");
        }
        // Read what is there rather than allocate what is announced.
        let mut data = Vec::new();
        std::io::Read::read_to_end(&mut std::io::Read::take(&mut self.reader, len), &mut data)?;
        if (data.len() as u64) < len {
            bail!("record {n}: truncated: {len} bytes announced, {} present", data.len());
        }
        let mut crc = [0u8; 4];
        if read_up_to(&mut self.reader, &mut crc)? < 4 {
            bail!("record {n}: truncated data checksum");
        }
        if masked_crc(&data) != u32::from_le_bytes(crc) {
            bail!("record {n}: data checksum mismatch (corrupted)");
        }
        self.index += 1;
        self.at += 16 + len;
        Ok(Some(data))
    }
}

/// Fills as much of `buf` as the stream has; the count read.
fn read_up_to(reader: &mut impl std::io::Read, buf: &mut [u8]) -> Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match reader.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(got)
}

impl<R: std::io::Read> Iterator for Records<R> {
    type Item = Result<Vec<u8>>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let record = self.next_record().transpose();
        self.failed = matches!(record, Some(Err(_)));
        record
    }
}

/// The records of TFRecord bytes, checksums verified; errors name the record.
pub fn read_records(bytes: &[u8]) -> Result<Vec<Vec<u8>>> {
    Records::new(bytes).collect()
}

fn points(pts: &[proto::MapPoint]) -> Vec<[f32; 2]> {
    pts.iter()
        .map(|p| [p.x.unwrap_or(0.0) as f32, p.y.unwrap_or(0.0) as f32])
        .collect()
}

/// A decoded scenario as a world scene.
pub fn convert(s: &proto::Scenario, source: &str) -> Result<WorldScene> {
    let id = s.scenario_id.clone().unwrap_or_default();
    let sdc = s.sdc_track_index.context("scenario has no sdc_track_index")? as usize;
    let mut tracks = Vec::new();
    let mut ego = None;
    for (i, t) in s.tracks.iter().enumerate() {
        let class = match t.object_type.unwrap_or(0) {
            1 => Class::Vehicle,
            2 => Class::Pedestrian,
            3 => Class::Cyclist,
            _ if i == sdc => Class::Vehicle,
            _ => continue,
        };
        let now = s.current_time_index.unwrap_or(0) as usize;
        let valid = |st: &&proto::ObjectState| st.valid.unwrap_or(false);
        let Some(sized) = t.states.get(now).filter(valid).or_else(|| t.states.iter().find(valid)) else {
            continue;
        };
        let (length, width) = (sized.length.unwrap_or(0.0), sized.width.unwrap_or(0.0));
        if !(length > 0.0 && width > 0.0) {
            continue;
        }
        let states = t
            .states
            .iter()
            .map(|st| {
                valid(&st).then(|| State {
                    x: st.center_x.unwrap_or(0.0) as f32,
                    y: st.center_y.unwrap_or(0.0) as f32,
                    heading: st.heading.unwrap_or(0.0),
                })
            })
            .collect();
        if i == sdc {
            ego = Some(tracks.len());
        }
        tracks.push(WorldTrack {
            id: t.id.unwrap_or(i as i32) as i64,
            class,
            length,
            width,
            states,
            hidden: Vec::new(),
        });
    }
    let ego = ego.with_context(|| format!("scenario {id}: the self-driving car (track {sdc}) has no valid state"))?;

    let mut lanes = Vec::new();
    let mut lane_index: HashMap<i64, usize> = HashMap::new();
    let mut exits = Vec::new();
    let mut crosswalks = Vec::new();
    let (mut drivable, mut edges) = (Vec::new(), Vec::new());
    for f in &s.map_features {
        if let Some(lane) = &f.lane {
            if lane.r#type == Some(3) || lane.polyline.len() < 2 {
                continue;
            }
            lane_index.insert(f.id.unwrap_or(-1), lanes.len());
            lanes.push(WorldLane {
                centre: points(&lane.polyline),
                width: DEFAULT_LANE_WIDTH_M,
                successors: vec![],
            });
            exits.push(lane.exit_lanes.clone());
        } else if let Some(cw) = &f.crosswalk {
            if cw.polygon.len() >= 3 {
                crosswalks.push(points(&cw.polygon));
            }
        } else if let Some(d) = &f.driveway {
            if d.polygon.len() >= 3 {
                drivable.push(points(&d.polygon));
            }
        } else if let Some(edge) = &f.road_edge {
            if edge.polyline.len() >= 2 {
                edges.push(points(&edge.polyline));
            }
        }
    }
    for (lane, exit) in lanes.iter_mut().zip(exits) {
        lane.successors = exit.iter().filter_map(|e| lane_index.get(e).copied()).collect();
    }
    let scene = WorldScene {
        vehicle_arrival_rate: None,
        id,
        source: source.to_string(),
        drivable: {
            drivable.extend(super::road::surface(&lanes, &edges));
            drivable
        },
        lanes,
        crosswalks,
        tracks,
        ego,
        origin: None,
    };
    scene.validate().with_context(|| format!("scenario {}", scene.id))?;
    Ok(scene)
}

/// The scenarios of a TFRecord file, one at a time (memory: one record);
/// the iterator owns the path, so it may outlive it.
pub fn scenarios(path: &Path) -> Result<impl Iterator<Item = Result<WorldScene>> + 'static> {
    let path = path.to_path_buf();
    let file = std::fs::File::open(&path).with_context(|| format!("cannot read {}", path.display()))?;
    if file.metadata().map(|m| m.len()).unwrap_or(0) == 0 {
        bail!("{}: empty file", path.display());
    }
    let records = Records::new(std::io::BufReader::new(file));
    Ok(records.enumerate().map(move |(i, r)| {
        let r = r.with_context(|| format!("{} is not a valid TFRecord file", path.display()))?;
        decode_scenario(&r, &format!("{} record {i}", path.display()))
    }))
}

/// One TFRecord record's `Scenario` protobuf as a world scene; `source`
/// names the record in errors.
pub fn decode_scenario(record: &[u8], source: &str) -> Result<WorldScene> {
    use prost::Message;
    let s = proto::Scenario::decode(record).with_context(|| format!("{source}: not a Scenario protobuf"))?;
    convert(&s, source)
}

/// Reads every scenario of a TFRecord file.
pub fn read_file(path: &Path) -> Result<Vec<WorldScene>> {
    scenarios(path)?.collect()
}

/// Present time steps sampled from a WOMD scenario: every step with 2 s of
/// history and 3 s of future inside its 91 steps (indices 20 to 60).
pub fn present_steps(scene: &WorldScene) -> std::ops::RangeInclusive<usize> {
    super::present_range(scene)
}
