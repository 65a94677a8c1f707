//! Physics extrapolation of a tracked agent, as nuscenes-devkit's models.
//!
//! Used twice, from this one source: the rasterizer draws the constant
//! magnitude of acceleration and yaw rate rollout ([`Model::Cm`]) of every seen
//! agent as the input's prior channel, and the host's physics baselines
//! evaluate all four models. Kinematics come from the poses at 0 s, -0.5 s
//! and -1.0 s: speed `v = |p(0) - p(-0.5)| / 0.5`, acceleration
//! `a = (v(0) - v(-0.5)) / 0.5`, yaw rate `ω = wrap(h(0) - h(-0.5)) / 0.5`,
//! 0 where a pose is missing. Poses are stepped at `DT`; speed never goes
//! below 0. All maths is `micromath`, so host and firmware agree bit for bit.

use crate::geometry::{sqrt, wrap_angle, Pose, DT, T};
use micromath::F32Ext;

/// Seconds between the poses the kinematics are taken from.
const SPAN_S: f32 = 0.5;

/// A physics model of nuscenes-devkit's `prediction/models/physics.py`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Model {
    /// Constant velocity and heading.
    Cv,
    /// Constant acceleration and heading.
    Ca,
    /// Constant magnitude of acceleration and yaw rate.
    Cm,
    /// Constant speed and yaw rate.
    Cy,
}

impl Model {
    fn uses_acceleration(self) -> bool {
        matches!(self, Model::Ca | Model::Cm)
    }

    fn uses_yaw_rate(self) -> bool {
        matches!(self, Model::Cm | Model::Cy)
    }
}

/// Speed (m/s), acceleration (m/s²) and yaw rate (rad/s) of an agent.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Kinematics {
    /// Speed now.
    pub speed: f32,
    /// Change of speed over the last half second, per second.
    pub acceleration: f32,
    /// Change of heading over the last half second, per second.
    pub yaw_rate: f32,
}

impl Kinematics {
    /// From the poses at 0 s, -0.5 s and -1.0 s (`None` where not observed).
    pub fn from_poses(now: Option<Pose>, half: Option<Pose>, one: Option<Pose>) -> Self {
        let speed = |a: Option<Pose>, b: Option<Pose>| match (a, b) {
            (Some(a), Some(b)) => {
                let (dx, dy) = (a.x - b.x, a.y - b.y);
                Some(sqrt(dx * dx + dy * dy) / SPAN_S)
            }
            _ => None,
        };
        let v0 = speed(now, half).unwrap_or(0.0);
        Self {
            speed: v0,
            acceleration: speed(half, one).map_or(0.0, |v1| (v0 - v1) / SPAN_S),
            yaw_rate: match (now, half) {
                (Some(a), Some(b)) => wrap_angle(a.heading - b.heading) / SPAN_S,
                _ => 0.0,
            },
        }
    }

    /// Calls `f(k, pose)` for `k = 0 .. T-1`: the present pose, then `model`'s
    /// extrapolation stepped at `DT`.
    pub fn rollout(&self, model: Model, start: Pose, mut f: impl FnMut(usize, Pose)) {
        let acceleration = if model.uses_acceleration() {
            self.acceleration
        } else {
            0.0
        };
        let yaw_rate = if model.uses_yaw_rate() { self.yaw_rate } else { 0.0 };
        let (mut pose, mut speed) = (start, self.speed);
        for k in 0..T {
            if k > 0 {
                speed = (speed + acceleration * DT).max(0.0);
                pose.heading += yaw_rate * DT;
                pose.x += speed * F32Ext::cos(pose.heading) * DT;
                pose.y += speed * F32Ext::sin(pose.heading) * DT;
            }
            f(k, pose);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_velocity_moves_one_metre_per_step_at_ten_metres_per_second() {
        let k = Kinematics::from_poses(
            Some(Pose::new(0.0, 1.0, 0.0)),
            Some(Pose::new(-5.0, 1.0, 0.0)),
            Some(Pose::new(-10.0, 1.0, 0.0)),
        );
        assert!((k.speed - 10.0).abs() < 1e-5 && k.acceleration.abs() < 1e-4 && k.yaw_rate == 0.0);
        let mut last = Pose::default();
        k.rollout(Model::Cv, Pose::new(0.0, 1.0, 0.0), |step, p| {
            assert!((p.x - step as f32).abs() < 1e-3, "{step}: {}", p.x);
            last = p;
        });
        assert!((last.x - (T - 1) as f32).abs() < 1e-3 && (last.y - 1.0).abs() < 1e-6);
    }

    #[test]
    fn braking_stops_and_never_reverses() {
        // 10 m/s now, 20 m/s half a second ago: -20 m/s², stopped after 5 steps.
        let k = Kinematics::from_poses(
            Some(Pose::new(0.0, 0.0, 0.0)),
            Some(Pose::new(-5.0, 0.0, 0.0)),
            Some(Pose::new(-15.0, 0.0, 0.0)),
        );
        let mut xs = [0f32; T];
        k.rollout(Model::Ca, Pose::default(), |step, p| xs[step] = p.x);
        assert!(xs.windows(2).all(|w| w[1] >= w[0]));
        assert!((xs[T - 1] - xs[5]).abs() < 1e-6);
    }

    #[test]
    fn yaw_rate_turns_and_wraps() {
        assert!((wrap_angle(3.0 * core::f32::consts::PI).abs() - core::f32::consts::PI).abs() < 1e-5);
        assert!((wrap_angle(0.5 + 4.0 * core::f32::consts::PI) - 0.5).abs() < 1e-5);
        let k = Kinematics::from_poses(Some(Pose::new(0.0, 0.0, 3.1)), Some(Pose::new(-1.0, 0.0, -3.1)), None);
        // From -3.1 to 3.1 is a turn of -0.083 rad, not +6.2.
        assert!((k.yaw_rate - (-0.0832 / 0.5)).abs() < 1e-2, "{}", k.yaw_rate);
        let mut heading = 0.0;
        k.rollout(Model::Cy, Pose::new(0.0, 0.0, 3.1), |_, p| heading = p.heading);
        assert!(heading < 3.1);
        let mut unchanged = 0.0;
        k.rollout(Model::Cv, Pose::new(0.0, 0.0, 3.1), |_, p| unchanged = p.heading);
        assert_eq!(unchanged, 3.1);
    }
}
