//! The physics baselines of nuscenes-devkit (`prediction/models/physics.py`),
//! turned into earliest occupancy maps.
//!
//! Kinematics of each seen agent from its states at 0 s and -0.5 s (and
//! -1.0 s for the acceleration): speed `v = |p(0) - p(-0.5)| / 0.5`,
//! acceleration `a = (v(0) - v(-0.5)) / 0.5`, yaw rate
//! `ω = wrap(h(0) - h(-0.5)) / 0.5`. Poses are stepped at `DT` for
//! `k = 1 .. T-1`; the agent's box at every predicted pose (and its present
//! box at `k = 0`) marks the cells it covers with the earliest `k`.
//! Non-drivable cells are 0. Baselines predict seen agents only: they
//! cannot foresee unseen vehicles.

use crate::sample::{wrap_angle, AgentKinematics};
use eomap::geometry::{CELLS, DT, T};
use eomap::raster::box_cells;
use eomap::scene::Pose;

/// A physics model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Baseline {
    /// Constant velocity and heading.
    Cv,
    /// Constant acceleration and heading.
    Ca,
    /// Constant magnitude of acceleration and yaw rate.
    Cm,
    /// Constant speed and yaw rate.
    Cy,
}

impl Baseline {
    /// All four, in the paper's order.
    pub const ALL: [Baseline; 4] = [Baseline::Cv, Baseline::Ca, Baseline::Cm, Baseline::Cy];

    /// Its name in tables and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Baseline::Cv => "cv",
            Baseline::Ca => "ca",
            Baseline::Cm => "cm",
            Baseline::Cy => "cy",
        }
    }

    fn uses_acceleration(self) -> bool {
        matches!(self, Baseline::Ca | Baseline::Cm)
    }

    fn uses_yaw_rate(self) -> bool {
        matches!(self, Baseline::Cm | Baseline::Cy)
    }
}

/// Speed, acceleration and yaw rate of an agent (0 where not observable).
pub fn kinematics(agent: &AgentKinematics) -> (f32, f32, f32) {
    let [now, half, one] = agent.poses;
    let speed = |a: Option<Pose>, b: Option<Pose>| match (a, b) {
        (Some(a), Some(b)) => Some((a.x - b.x).hypot(a.y - b.y) / 0.5),
        _ => None,
    };
    let v0 = speed(now, half).unwrap_or(0.0);
    let accel = speed(half, one).map_or(0.0, |v1| (v0 - v1) / 0.5);
    let yaw_rate = match (now, half) {
        (Some(a), Some(b)) => wrap_angle(a.heading - b.heading) / 0.5,
        _ => 0.0,
    };
    (v0, accel, yaw_rate)
}

/// The EOM (U5F3 bits, row-major) a baseline predicts for a sample.
pub fn predict(model: Baseline, agents: &[AgentKinematics], drivable: &[bool]) -> Vec<u8> {
    let mut steps: Vec<u8> = drivable.iter().map(|&d| if d { T as u8 } else { 0 }).collect();
    debug_assert_eq!(steps.len(), CELLS);
    for agent in agents {
        let Some(mut pose) = agent.poses[0] else { continue };
        let (mut speed, accel, yaw_rate) = kinematics(agent);
        let accel = if model.uses_acceleration() { accel } else { 0.0 };
        let yaw_rate = if model.uses_yaw_rate() { yaw_rate } else { 0.0 };
        for k in 0..T {
            if k > 0 {
                speed = (speed + accel * DT).max(0.0);
                pose.heading += yaw_rate * DT;
                pose.x += speed * pose.heading.cos() * DT;
                pose.y += speed * pose.heading.sin() * DT;
            }
            box_cells(pose, agent.size[0], agent.size[1], |cell| {
                if let Some(s) = steps.get_mut(cell) {
                    *s = (*s).min(k as u8);
                }
            });
        }
    }
    steps.into_iter().map(|s| s * 8).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Class;
    use eomap::geometry::{cell_of, Point};

    #[test]
    fn constant_velocity_reaches_cells_in_time() {
        // 10 m/s along +x from x = 0: the cell at x = 20 is reached (front at 20) at about k = 18.
        let agent = AgentKinematics {
            size: [4.0, 2.0],
            class: Class::Vehicle,
            poses: [
                Some(Pose::new(0.0, 10.0, 0.0)),
                Some(Pose::new(-5.0, 10.0, 0.0)),
                Some(Pose::new(-10.0, 10.0, 0.0)),
            ],
        };
        assert_eq!(kinematics(&agent), (10.0, 0.0, 0.0));
        let bits = predict(Baseline::Cv, &[agent], &[true; CELLS]);
        let cell = cell_of(Point::new(20.0, 10.0)).unwrap().index();
        let k = bits[cell] / 8;
        assert!((17..=19).contains(&k), "{k}");
        // Its present cells are 0, far cells free.
        assert_eq!(bits[cell_of(Point::new(0.0, 10.0)).unwrap().index()], 0);
        assert_eq!(bits[cell_of(Point::new(20.0, -10.0)).unwrap().index()], 240);
        // Non-drivable is 0 whatever the agents.
        assert!(predict(Baseline::Cy, &[], &[false; CELLS]).iter().all(|&b| b == 0));
    }
}
