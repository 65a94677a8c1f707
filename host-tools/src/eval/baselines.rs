//! The physics baselines of nuscenes-devkit (`prediction/models/physics.py`),
//! turned into earliest occupancy maps.
//!
//! Kinematics and rollout are the kernel's ([`eomap::kinematics`], the same
//! code that draws the prior channel); the agent's box at every predicted
//! pose (and its present box at `k = 0`) marks the cells it covers with the
//! earliest `k`.
//! Non-drivable cells are 0. Baselines predict seen agents only: they
//! cannot foresee unseen vehicles.

use crate::data::sample::AgentKinematics;
use eomap::coverage::box_cells;
use eomap::geometry::{CELLS, T};
use eomap::kinematics::{Kinematics, Model};

/// The four physics models, as the kernel's [`Model`] (one implementation).
pub type Baseline = Model;

/// All four, in the paper's order.
pub const ALL: [Baseline; 4] = [Model::Cv, Model::Ca, Model::Cm, Model::Cy];

/// A baseline's name in tables and JSON.
pub fn name(model: Baseline) -> &'static str {
    match model {
        Model::Cv => "cv",
        Model::Ca => "ca",
        Model::Cm => "cm",
        Model::Cy => "cy",
    }
}

/// Speed, acceleration and yaw rate of an agent (0 where not observable).
pub fn kinematics(agent: &AgentKinematics) -> Kinematics {
    let [now, half, one] = agent.poses;
    Kinematics::from_poses(now, half, one)
}

/// The EOM (U5F3 bits, row-major) a baseline predicts for a sample.
pub fn predict(model: Baseline, agents: &[AgentKinematics], drivable: &[bool]) -> Vec<u8> {
    let mut steps: Vec<u8> = drivable.iter().map(|&d| if d { T as u8 } else { 0 }).collect();
    debug_assert_eq!(steps.len(), CELLS);
    for agent in agents {
        let Some(now) = agent.poses[0] else { continue };
        kinematics(agent).rollout(model, now, |k, pose| {
            box_cells(pose, agent.size[0], agent.size[1], |cell| {
                if let Some(s) = steps.get_mut(cell) {
                    *s = (*s).min(k as u8);
                }
            });
        });
    }
    steps.into_iter().map(|s| s * 8).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::world::Class;
    use eomap::geometry::{cell_of, Point};
    use eomap::scene::Pose;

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
        let k = kinematics(&agent);
        assert!((k.speed - 10.0).abs() < 1e-5 && k.acceleration.abs() < 1e-3 && k.yaw_rate == 0.0);
        let bits = predict(Model::Cv, &[agent], &[true; CELLS]);
        let cell = cell_of(Point::new(20.0, 10.0)).unwrap().index();
        let k = bits[cell] / 8;
        assert!((17..=19).contains(&k), "{k}");
        // Its present cells are 0, far cells free.
        assert_eq!(bits[cell_of(Point::new(0.0, 10.0)).unwrap().index()], 0);
        assert_eq!(bits[cell_of(Point::new(20.0, -10.0)).unwrap().index()], 240);
        // Non-drivable is 0 whatever the agents.
        assert!(predict(Model::Cy, &[], &[false; CELLS]).iter().all(|&b| b == 0));
    }
}
