//! A route follower working only from what the simulator publishes to any
//! policy: the route, and per tick the ego state and navigation command. It
//! builds a short speed-profiled trajectory along the route ahead and hands
//! it to the `TrajectoryController`.

use mineloop_protocol::v1::{Control, Route};

use crate::controller::{TrajectoryController, TrajectoryPoint};
use crate::{Observation, Policy};

/// Lateral acceleration the follower allows in bends (m/s^2).
const LATERAL_ACCEL: f64 = 1.0;
/// How far ahead the trajectory reaches (m).
const HORIZON_M: f64 = 90.0;

/// Follows the route centreline at the speed limit, slowing for bends and
/// stopping at the goal.
#[derive(Default)]
pub struct RouteFollower {
    points: Vec<(f64, f64, f64, f64)>, // x, y, s, speed limit
    length: f64,
    index: usize,
    controller: TrajectoryController,
    last_sim_ns: Option<u64>,
}

impl RouteFollower {
    fn curvature_speed(&self, i: usize) -> f64 {
        let n = self.points.len();
        let (a, b, c) = (i.saturating_sub(6), i, (i + 6).min(n - 1));
        if a == b || b == c {
            return f64::INFINITY;
        }
        let h1 = (self.points[b].1 - self.points[a].1).atan2(self.points[b].0 - self.points[a].0);
        let h2 = (self.points[c].1 - self.points[b].1).atan2(self.points[c].0 - self.points[b].0);
        let mut dh = h2 - h1;
        while dh > std::f64::consts::PI {
            dh -= std::f64::consts::TAU;
        }
        while dh < -std::f64::consts::PI {
            dh += std::f64::consts::TAU;
        }
        let ds = (self.points[c].2 - self.points[a].2).max(1e-3) / 2.0;
        let k = dh.abs() / ds;
        if k < 1e-6 {
            f64::INFINITY
        } else {
            (LATERAL_ACCEL / k).sqrt()
        }
    }
}

impl Policy for RouteFollower {
    fn name(&self) -> &str {
        "route-follower"
    }

    fn reset(&mut self, route: &Route) {
        self.points = route
            .points
            .iter()
            .map(|p| {
                let pos = p.position.unwrap_or_default();
                (pos.x, pos.y, p.s, p.speed_limit)
            })
            .collect();
        self.length = route.length_m;
        self.index = 0;
        self.last_sim_ns = None;
        self.controller.reset();
    }

    fn act(&mut self, obs: &Observation) -> Control {
        let Some(ego) = obs.bundle.ego.as_ref() else {
            return Control {
                brake: 1.0,
                ..Default::default()
            };
        };
        let dt = crate::control_period(obs, &mut self.last_sim_ns);
        let pos = ego
            .pose
            .as_ref()
            .and_then(|p| p.position)
            .unwrap_or_default();
        let yaw = ego.yaw;
        if self.points.is_empty() {
            return self.controller.control(&[], ego.speed, dt);
        }
        // Closest route point near the last one (progress is monotonic).
        let lo = self.index.saturating_sub(10);
        let hi = (self.index + 60).min(self.points.len());
        let d2 = |i: usize| (self.points[i].0 - pos.x).powi(2) + (self.points[i].1 - pos.y).powi(2);
        self.index = (lo..hi)
            .min_by(|&a, &b| d2(a).total_cmp(&d2(b)))
            .unwrap_or(self.index);
        let (c, s) = (yaw.cos(), yaw.sin());
        let s0 = self.points[self.index].2;
        let mut traj = Vec::new();
        for i in self.index..self.points.len() {
            let (x, y, sp, limit) = self.points[i];
            if sp - s0 > HORIZON_M {
                break;
            }
            let (dx, dy) = (x - pos.x, y - pos.y);
            let to_goal = (self.length - sp).max(0.0);
            // Arrive at the goal still rolling slowly so it is reached.
            let v_goal = (2.0 * 0.6 * to_goal).sqrt() + 0.8;
            traj.push(TrajectoryPoint {
                x: c * dx + s * dy,
                y: -s * dx + c * dy,
                v: limit.min(self.curvature_speed(i)).min(v_goal),
            });
        }
        self.controller.control(&traj, ego.speed, dt)
    }
}
