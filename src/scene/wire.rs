//! A compact binary form of ego-frame scenes, for baking scenes into
//! firmware (and for any link that carries scenes to the device).
//!
//! ```text
//! container: "EOMS", u16 version (1), u16 scene count, u32 total length,
//!            scenes..., u32 CRC-32 of everything before it
//! scene:     u16 lanes, u16 crosswalks, u16 drivable, u16 agents,
//!            ego track, lanes, crosswalks, drivable polygons, agent tracks
//! track:     u8 class (0 vehicle, 1 pedestrian, 2 cyclist), f32 length, f32 width,
//!            u8 steps, steps x (u8 observed, f32 x, f32 y, f32 heading), oldest first
//! lane:      u16 points, f32 width, points x (f32 x, f32 y)
//! polygon:   u16 points, points x (f32 x, f32 y)
//! ```
//!
//! Everything little-endian. [`Scenes::parse`] checks the framing and
//! checksum once; [`Scenes::decode`] then fills a caller-owned [`Scene`]
//! with checked reads, so a damaged input is an [`Error`], never a panic.

use super::{AgentClass, Lane, Polygon, Pose, Scene, Track};
use crate::error::Error;
use crate::geometry::Point;

/// Magic of a scene container.
pub const MAGIC: [u8; 4] = *b"EOMS";
/// Format version.
pub const VERSION: u16 = 1;
const HEADER: usize = 12;

/// A checked scene container, borrowed.
#[derive(Clone, Copy, Debug)]
pub struct Scenes<'a> {
    body: &'a [u8],
    count: u16,
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], Error> {
        let chunk = self.bytes.get(self.at..self.at + N).ok_or(Error::Truncated)?;
        self.at += N;
        let mut out = [0u8; N];
        out.copy_from_slice(chunk);
        Ok(out)
    }
    fn u8(&mut self) -> Result<u8, Error> {
        Ok(self.take::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, Error> {
        Ok(u16::from_le_bytes(self.take()?))
    }
    fn f32(&mut self) -> Result<f32, Error> {
        Ok(f32::from_le_bytes(self.take()?))
    }
    fn point(&mut self) -> Result<Point, Error> {
        Ok(Point::new(self.f32()?, self.f32()?))
    }
    fn track(&mut self) -> Result<Track, Error> {
        let class = match self.u8()? {
            0 => AgentClass::Vehicle,
            1 => AgentClass::Pedestrian,
            2 => AgentClass::Cyclist,
            _ => return Err(Error::Shape),
        };
        let mut track = Track::new(class, self.f32()?, self.f32()?);
        for _ in 0..self.u8()? {
            let observed = self.u8()? != 0;
            let pose = Pose::new(self.f32()?, self.f32()?, self.f32()?);
            track.push(observed.then_some(pose));
        }
        Ok(track)
    }
    fn points<const N: usize>(&mut self) -> Result<heapless::Vec<Point, N>, Error> {
        let n = self.u16()?;
        let mut points = heapless::Vec::new();
        for _ in 0..n {
            points.push(self.point()?).map_err(|_| Error::Capacity)?;
        }
        Ok(points)
    }
}

impl<'a> Scenes<'a> {
    /// Checks magic, version, length and checksum.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, Error> {
        if bytes.len() < HEADER + 4 {
            return Err(Error::Truncated);
        }
        if bytes.get(..4) != Some(&MAGIC[..]) {
            return Err(Error::BadMagic);
        }
        let mut r = Reader { bytes, at: 4 };
        let version = r.u16()?;
        if version != VERSION {
            return Err(Error::UnsupportedVersion(version));
        }
        let count = r.u16()?;
        let total = u32::from_le_bytes(r.take()?) as usize;
        if bytes.len() < total || total < HEADER + 4 {
            return Err(Error::Truncated);
        }
        if bytes.len() > total {
            return Err(Error::TrailingBytes);
        }
        let (body, crc) = bytes.split_at_checked(total - 4).ok_or(Error::Truncated)?;
        if crate::crc::crc32(body.iter().copied()).to_le_bytes() != crc {
            return Err(Error::Checksum);
        }
        Ok(Self { body, count })
    }

    /// Number of scenes.
    pub fn len(&self) -> usize {
        self.count as usize
    }

    /// No scene.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Decodes scene `index` into `scene` (its previous contents replaced).
    /// Walks the scenes before it, so decode in order for long containers.
    pub fn decode(&self, index: usize, scene: &mut Scene) -> Result<(), Error> {
        if index >= self.len() {
            return Err(Error::Shape);
        }
        let mut r = Reader {
            bytes: self.body,
            at: HEADER,
        };
        for i in 0..=index {
            let counts = [r.u16()?, r.u16()?, r.u16()?, r.u16()?];
            let ego = r.track()?;
            if i == index {
                scene.lanes.clear();
                scene.crosswalks.clear();
                scene.drivable.clear();
                scene.agents.clear();
                scene.ego = ego;
            }
            for _ in 0..counts[0] {
                let centre = r.points()?;
                let width = r.f32()?;
                if i == index {
                    scene.push_lane(Lane { centre, width })?;
                }
            }
            for k in 0..2 {
                for _ in 0..counts[1 + k] {
                    let polygon = Polygon { points: r.points()? };
                    if i == index {
                        if k == 0 {
                            scene.push_crosswalk(polygon)?;
                        } else {
                            scene.push_drivable(polygon)?;
                        }
                    }
                }
            }
            for _ in 0..counts[3] {
                let track = r.track()?;
                if i == index {
                    scene.push_agent(track)?;
                }
            }
        }
        Ok(())
    }
}

/// Encodes scenes into a container (host side).
#[cfg(feature = "std")]
pub fn encode(scenes: &[Scene]) -> std::vec::Vec<u8> {
    use std::vec::Vec;
    fn f(out: &mut Vec<u8>, v: f32) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    fn track(out: &mut Vec<u8>, t: &Track) {
        out.push(match t.class {
            AgentClass::Vehicle => 0,
            AgentClass::Pedestrian => 1,
            AgentClass::Cyclist => 2,
        });
        f(out, t.length);
        f(out, t.width);
        out.push(t.len() as u8);
        for ago in (0..t.len()).rev() {
            let p = t.pose_ago(ago);
            out.push(p.is_some() as u8);
            let p = p.unwrap_or_default();
            f(out, p.x);
            f(out, p.y);
            f(out, p.heading);
        }
    }
    fn points(out: &mut Vec<u8>, pts: &[Point]) {
        out.extend_from_slice(&(pts.len() as u16).to_le_bytes());
        for p in pts {
            f(out, p.x);
            f(out, p.y);
        }
    }
    let mut out = Vec::new();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(scenes.len() as u16).to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    for s in scenes {
        for n in [s.lanes.len(), s.crosswalks.len(), s.drivable.len(), s.agents.len()] {
            out.extend_from_slice(&(n as u16).to_le_bytes());
        }
        track(&mut out, &s.ego);
        for l in &s.lanes {
            points(&mut out, &l.centre);
            f(&mut out, l.width);
        }
        for p in s.crosswalks.iter().chain(&s.drivable) {
            points(&mut out, &p.points);
        }
        for a in &s.agents {
            track(&mut out, a);
        }
    }
    let total = (out.len() + 4) as u32;
    out[8..12].copy_from_slice(&total.to_le_bytes());
    let crc = crate::crc::crc32(out.iter().copied());
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;
    use crate::geometry::HISTORY_LEN;
    use crate::Raster;

    fn scene() -> Scene {
        let mut s = Scene::new(4.6, 1.9);
        for k in 0..HISTORY_LEN {
            s.ego.push(Some(Pose::new(-(20 - k as i32) as f32 * 0.5, 0.0, 0.0)));
        }
        s.push_lane(Lane::new(&[Point::new(-10.0, 0.0), Point::new(40.0, 1.0)], 3.5).unwrap())
            .unwrap();
        s.push_crosswalk(
            Polygon::new(&[
                Point::new(20.0, -5.0),
                Point::new(24.0, -5.0),
                Point::new(24.0, 5.0),
                Point::new(20.0, 5.0),
            ])
            .unwrap(),
        )
        .unwrap();
        let mut t = Track::new(AgentClass::Pedestrian, 0.5, 0.5);
        t.push(None);
        t.push(Some(Pose::new(22.0, 3.0, 1.0)));
        s.push_agent(t).unwrap();
        s
    }

    #[test]
    fn round_trip_draws_the_same_raster() {
        let scenes = [
            scene(),
            Scene {
                agents: heapless::Vec::new(),
                ..scene()
            },
        ];
        let bytes = encode(&scenes);
        let parsed = Scenes::parse(&bytes).unwrap();
        assert_eq!(parsed.len(), 2);
        let mut decoded = Scene::new(1.0, 1.0);
        for (i, original) in scenes.iter().enumerate() {
            parsed.decode(i, &mut decoded).unwrap();
            let (mut a, mut b) = (Raster::new(), Raster::new());
            a.draw(original).unwrap();
            b.draw(&decoded).unwrap();
            assert_eq!(a, b);
            assert_eq!(decoded.agents.len(), original.agents.len());
        }
        assert_eq!(parsed.decode(2, &mut decoded), Err(Error::Shape));
    }

    #[test]
    fn damage_is_refused() {
        let bytes = encode(&[scene()]);
        for len in 0..bytes.len() {
            assert!(Scenes::parse(&bytes[..len]).is_err());
        }
        for at in 12..bytes.len() {
            let mut bad = bytes.clone();
            bad[at] ^= 1;
            assert_eq!(Scenes::parse(&bad).unwrap_err(), Error::Checksum);
        }
    }
}
