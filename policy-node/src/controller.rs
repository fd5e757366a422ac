//! Turns a trajectory into steering, throttle and brake: pure pursuit for
//! steering, PI control with a brake band for speed. Learned planners emit
//! trajectories and use this same controller.

use mineloop_protocol::v1::Control;

/// A trajectory point in the ego frame (x forward, y left) with a speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectoryPoint {
    /// Forward (m).
    pub x: f64,
    /// Left (m).
    pub y: f64,
    /// Target speed at this point (m/s).
    pub v: f64,
}

/// Gains and limits of the controller.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerConfig {
    /// Front to rear axle (m).
    pub wheelbase_m: f64,
    /// Steering angle at steer = 1 (rad).
    pub max_steer_rad: f64,
    /// Lookahead = base + gain * speed, clamped.
    pub lookahead_base_m: f64,
    /// Lookahead growth with speed (s).
    pub lookahead_gain_s: f64,
    /// Shortest and longest lookahead (m).
    pub lookahead_min_m: f64,
    /// Longest lookahead (m).
    pub lookahead_max_m: f64,
    /// Proportional speed gain (throttle per m/s).
    pub kp: f64,
    /// Integral speed gain (throttle per m).
    pub ki: f64,
    /// Brake per m/s of overspeed beyond the dead band.
    pub kb: f64,
    /// Overspeed tolerated before braking (m/s).
    pub brake_band: f64,
    /// Comfortable deceleration used to preview speed drops (m/s^2).
    pub decel: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            wheelbase_m: 5.9,
            max_steer_rad: 0.42,
            lookahead_base_m: 8.0,
            lookahead_gain_s: 1.0,
            lookahead_min_m: 10.0,
            lookahead_max_m: 30.0,
            kp: 0.35,
            ki: 0.06,
            kb: 0.3,
            brake_band: 0.4,
            decel: 0.8,
        }
    }
}

/// Pure pursuit plus PI speed control, with state (the integral).
#[derive(Clone, Debug, Default)]
pub struct TrajectoryController {
    /// Gains and limits.
    pub config: ControllerConfig,
    integral: f64,
}

impl TrajectoryController {
    /// A controller with `config`.
    pub fn new(config: ControllerConfig) -> Self {
        Self {
            config,
            integral: 0.0,
        }
    }

    /// Forgets the integral state.
    pub fn reset(&mut self) {
        self.integral = 0.0;
    }

    /// Control that follows `traj` (ego frame, ordered by distance) at
    /// current speed `v` (m/s), for a tick of `dt` seconds. An empty
    /// trajectory brakes to a stop.
    pub fn control(&mut self, traj: &[TrajectoryPoint], v: f64, dt: f64) -> Control {
        let c = &self.config;
        if traj.is_empty() {
            self.integral = 0.0;
            return Control {
                brake: 1.0,
                ..Default::default()
            };
        }
        // Steering: pure pursuit on the first point beyond the lookahead.
        let ld = (c.lookahead_base_m + c.lookahead_gain_s * v.max(0.0))
            .clamp(c.lookahead_min_m, c.lookahead_max_m);
        let target = traj
            .iter()
            .find(|p| p.x > 0.0 && (p.x * p.x + p.y * p.y).sqrt() >= ld)
            .or(traj.last())
            .copied()
            .unwrap_or(TrajectoryPoint {
                x: ld,
                y: 0.0,
                v: 0.0,
            });
        let d2 = (target.x * target.x + target.y * target.y).max(1e-6);
        let curvature = 2.0 * target.y / d2;
        let steer = ((c.wheelbase_m * curvature).atan() / c.max_steer_rad).clamp(-1.0, 1.0);

        // Speed: the lowest speed the trajectory asks for within braking
        // reach, relaxed by the distance left to slow down.
        let mut dist = 0.0;
        let mut prev = (0.0, 0.0);
        let mut v_target = f64::INFINITY;
        let reach = v * v / (2.0 * c.decel) + 10.0;
        for p in traj {
            dist += ((p.x - prev.0).powi(2) + (p.y - prev.1).powi(2)).sqrt();
            prev = (p.x, p.y);
            let allowed = (p.v * p.v + 2.0 * c.decel * (dist - 3.0).max(0.0)).sqrt();
            v_target = v_target.min(allowed);
            if dist > reach {
                break;
            }
        }
        let err = v_target - v;
        let (throttle, brake) = if err < -c.brake_band {
            self.integral = 0.0;
            (0.0, (c.kb * (-err - c.brake_band)).clamp(0.05, 1.0))
        } else {
            self.integral = (self.integral + err * dt).clamp(0.0, 8.0);
            ((c.kp * err + c.ki * self.integral).clamp(0.0, 1.0), 0.0)
        };
        Control {
            tick: 0,
            steer,
            throttle,
            brake,
            reverse: false,
            source: String::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(v: f64) -> Vec<TrajectoryPoint> {
        (1..60)
            .map(|i| TrajectoryPoint {
                x: i as f64,
                y: 0.0,
                v,
            })
            .collect()
    }

    #[test]
    fn speeds_up_when_slow_and_brakes_when_fast() {
        let mut c = TrajectoryController::default();
        let slow = c.control(&straight(10.0), 2.0, 0.1);
        assert!(slow.throttle > 0.5 && slow.brake == 0.0, "{slow:?}");
        let fast = c.control(&straight(5.0), 12.0, 0.1);
        assert!(fast.throttle == 0.0 && fast.brake > 0.0, "{fast:?}");
    }

    #[test]
    fn steers_towards_the_side_of_the_path() {
        let mut c = TrajectoryController::default();
        let left: Vec<_> = (1..60)
            .map(|i| TrajectoryPoint {
                x: i as f64,
                y: 0.05 * i as f64,
                v: 5.0,
            })
            .collect();
        assert!(c.control(&left, 5.0, 0.1).steer > 0.05);
        let right: Vec<_> = left
            .iter()
            .map(|p| TrajectoryPoint { y: -p.y, ..*p })
            .collect();
        assert!(c.control(&right, 5.0, 0.1).steer < -0.05);
        assert!(c.control(&straight(5.0), 5.0, 0.1).steer.abs() < 1e-9);
    }

    #[test]
    fn previews_a_stop_ahead() {
        let mut c = TrajectoryController::default();
        let mut traj = straight(10.0);
        for p in traj.iter_mut().filter(|p| p.x > 20.0) {
            p.v = 0.0;
        }
        let ctl = c.control(&traj, 10.0, 0.1);
        assert!(ctl.brake > 0.0, "{ctl:?}");
    }

    #[test]
    fn empty_trajectory_brakes() {
        let mut c = TrajectoryController::default();
        assert_eq!(c.control(&[], 3.0, 0.1).brake, 1.0);
    }
}
