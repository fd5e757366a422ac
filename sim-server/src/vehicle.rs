//! The ego haul truck on rapier: a 6-DoF rigid chassis carried by four
//! ray-cast wheels (rapier's `DynamicRayCastVehicleController`, a port of
//! Bullet's raycast vehicle) with suspension, wheel spin and steering.
//!
//! Degrees of freedom (the 16 of the paper's model):
//! - chassis: 6, integrated by rapier's rigid-body solver (dynamic);
//! - suspension travel, one per wheel (4): spring-damper force from each
//!   wheel's ray cast every physics step, scaled by the sprung mass
//!   (dynamic force, the wheel itself is massless);
//! - wheel spin, one per wheel (4): integrated from the contact-patch
//!   velocity (kinematic rolling, slip limited by the friction ellipse);
//! - steering, front left and front right (2): a rate-limited hydraulic
//!   actuator following the commanded angle (first-order, dynamic state).
//!
//! Rear duals are lumped into one wheel per side.

use rapier3d::control::{DynamicRayCastVehicleController, WheelTuning};
use rapier3d::prelude::*;

/// Dimensions, masses and drivetrain limits of a haul truck.
///
/// Defaults are those of a 220-240 t class rigid-frame haul truck (Caterpillar
/// 793F spec sheet values, rounded): see sim-server/README.md for sources.
#[derive(Clone, Debug, PartialEq)]
pub struct TruckSpec {
    /// Empty operating mass (kg).
    pub empty_mass_kg: f32,
    /// Overall length (m).
    pub length_m: f32,
    /// Overall width (m).
    pub width_m: f32,
    /// Overall height to the canopy (m).
    pub height_m: f32,
    /// Front to rear axle (m).
    pub wheelbase_m: f32,
    /// Track between the wheel centres (m).
    pub track_m: f32,
    /// Tyre rolling radius (m).
    pub wheel_radius_m: f32,
    /// Ground clearance under the frame (m).
    pub clearance_m: f32,
    /// Largest front-wheel steering angle (rad).
    pub max_steer_rad: f32,
    /// Steering actuator rate (rad/s).
    pub steer_rate_rad_s: f32,
    /// Gross engine power available at the wheels (W).
    pub drive_power_w: f32,
    /// Rimpull limit at low speed (N).
    pub max_tractive_force_n: f32,
    /// Retarder (dynamic braking) power (W).
    pub retarder_power_w: f32,
    /// Retarder force limit (N).
    pub max_retarder_force_n: f32,
    /// Service brake force at full pedal (N).
    pub max_service_brake_force_n: f32,
    /// Rolling resistance coefficient of the haul road.
    pub rolling_resistance: f32,
    /// Tyre-road friction coefficient (dry gravel).
    pub friction: f32,
}

impl Default for TruckSpec {
    fn default() -> Self {
        Self {
            empty_mass_kg: 159_000.0,
            length_m: 13.0,
            width_m: 7.6,
            height_m: 6.5,
            wheelbase_m: 5.9,
            track_m: 5.6,
            wheel_radius_m: 1.8,
            clearance_m: 0.9,
            max_steer_rad: 0.42,
            steer_rate_rad_s: 0.35,
            drive_power_w: 1_790_000.0,
            max_tractive_force_n: 550_000.0,
            retarder_power_w: 2_500_000.0,
            max_retarder_force_n: 500_000.0,
            max_service_brake_force_n: 1_100_000.0,
            rolling_resistance: 0.02,
            friction: 0.65,
        }
    }
}

/// Suspension rest length (m).
const REST_LENGTH: f32 = 0.6;
/// Static sag of the suspension under the sprung mass (m).
const STATIC_SAG: f32 = 0.1;
/// Names of the wheels, in controller order.
pub const WHEEL_NAMES: [&str; 4] = ["front_left", "front_right", "rear_left", "rear_right"];

/// Actuation applied during one physics step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Actuation {
    /// Steering in [-1, 1], positive left.
    pub steer: f32,
    /// Throttle in [0, 1].
    pub throttle: f32,
    /// Brake in [0, 1].
    pub brake: f32,
    /// Reverse gear.
    pub reverse: bool,
}

/// The truck in a rapier world.
pub struct Truck {
    /// Its spec.
    pub spec: TruckSpec,
    /// Payload (kg).
    pub payload_kg: f32,
    /// The chassis body; its frame is the ego frame (x forward, y left, z
    /// up, origin at the rear axle centre on the ground at static sag).
    pub body: RigidBodyHandle,
    /// The chassis collider (frame and body box).
    pub collider: ColliderHandle,
    controller: DynamicRayCastVehicleController,
    steer_angle: f32,
    prev_speed: f32,
    accel: f32,
    spin_rates: [f32; 4],
    /// Friction coefficient and rolling resistance under each wheel.
    grip: [(f32, f32); 4],
}

impl Truck {
    /// Spawns the truck with its ego frame at `pose` in `world`.
    pub fn spawn(world: &mut PhysicsWorld, spec: TruckSpec, payload_kg: f32, pose: Pose) -> Truck {
        let body = world.insert_body(
            RigidBodyBuilder::dynamic()
                .pose(pose)
                .can_sleep(false)
                .additional_mass_properties(MassProperties::new(
                    // Payload sits in the dump body, behind the cab, above the frame.
                    Vector::new(spec.wheelbase_m * 0.35, 0.0, spec.clearance_m + 3.0),
                    payload_kg.max(0.0),
                    Vector::new(1.0, 1.0, 1.0) * payload_kg.max(0.0) * 6.0,
                )),
        );
        let box_h = (spec.height_m - spec.clearance_m) / 2.0;
        let collider = world.insert_collider(
            ColliderBuilder::cuboid(spec.length_m / 2.0, spec.width_m / 2.0, box_h)
                .translation(Vector::new(
                    spec.wheelbase_m / 2.0,
                    0.0,
                    spec.clearance_m + box_h,
                ))
                .mass(spec.empty_mass_kg)
                .friction(0.4)
                .active_events(ActiveEvents::COLLISION_EVENTS),
            Some(body),
        );
        let mut controller = DynamicRayCastVehicleController::new(body);
        controller.index_up_axis = 2;
        controller.index_forward_axis = 0;
        // Per wheel, the spring carries a quarter of the weight at STATIC_SAG:
        // force = k * compression * sprung_mass, so k = g / (4 * sag).
        let k = 9.81 / (4.0 * STATIC_SAG);
        let omega = (4.0 * k).sqrt();
        let tuning = WheelTuning {
            suspension_stiffness: k,
            suspension_compression: 0.35 * omega / 2.0,
            suspension_damping: 0.45 * omega / 2.0,
            max_suspension_travel: 0.35,
            side_friction_stiffness: 1.0,
            // The controller's longitudinal limit is twice this (its
            // friction ellipse halves the forward impulse).
            friction_slip: spec.friction,
            max_suspension_force: 4.0 * 9.81 * (spec.empty_mass_kg + 400_000.0),
        };
        let hard_z = spec.wheel_radius_m + REST_LENGTH - STATIC_SAG;
        let half_track = spec.track_m / 2.0;
        for (x, y) in [
            (spec.wheelbase_m, half_track),
            (spec.wheelbase_m, -half_track),
            (0.0, half_track),
            (0.0, -half_track),
        ] {
            controller.add_wheel(
                Vector::new(x, y, hard_z),
                -Vector::Z,
                // The controller rolls along normal x axle: up x (-y) = +x.
                -Vector::Y,
                REST_LENGTH,
                spec.wheel_radius_m,
                &tuning,
            );
        }
        let (spec_friction, spec_rr) = (spec.friction, spec.rolling_resistance);
        Truck {
            spec,
            payload_kg,
            body,
            collider,
            controller,
            steer_angle: 0.0,
            prev_speed: 0.0,
            accel: 0.0,
            spin_rates: [0.0; 4],
            grip: [(spec_friction, spec_rr); 4],
        }
    }

    /// Sets the friction coefficient and rolling resistance under each
    /// wheel (in `WHEEL_NAMES` order) for the next steps.
    pub fn set_grip(&mut self, grip: [(f32, f32); 4]) {
        self.grip = grip;
    }

    /// World positions of the wheels' centres (where the ground under them
    /// is looked up).
    pub fn wheel_positions(&self, world: &PhysicsWorld) -> [Vector; 4] {
        let pose = world.bodies[self.body].position();
        let w = self.controller.wheels();
        [0, 1, 2, 3].map(|i| pose * w[i].chassis_connection_point_cs)
    }

    /// Total mass (kg).
    pub fn mass(&self, world: &PhysicsWorld) -> f32 {
        world.bodies[self.body].mass()
    }

    /// Signed speed along the ego x axis (m/s).
    pub fn speed(&self, world: &PhysicsWorld) -> f32 {
        let rb = &world.bodies[self.body];
        let fwd = rb.position().rotation * Vector::X;
        rb.linvel().dot(fwd)
    }

    /// Mean front-wheel steering angle (rad).
    pub fn steer_angle(&self) -> f32 {
        self.steer_angle
    }

    /// Longitudinal acceleration over the last physics step (m/s^2).
    pub fn acceleration(&self) -> f32 {
        self.accel
    }

    /// Wheel spin rates over the last physics step (rad/s), in `WHEEL_NAMES` order.
    pub fn spin_rates(&self) -> [f32; 4] {
        self.spin_rates
    }

    /// The wheels, in `WHEEL_NAMES` order.
    pub fn wheels(&self) -> &[rapier3d::control::Wheel] {
        self.controller.wheels()
    }

    /// Applies `act` and advances the world by one physics step of `dt`.
    pub fn step(&mut self, world: &mut PhysicsWorld, act: Actuation, dt: f32) {
        let spec = &self.spec;
        let v = self.speed(world);
        let mass = self.mass(world);
        let weight = mass * 9.81;

        // Steering actuator: rate-limited towards the commanded angle.
        let target = act.steer.clamp(-1.0, 1.0) * spec.max_steer_rad;
        let max_delta = spec.steer_rate_rad_s * dt;
        self.steer_angle += (target - self.steer_angle).clamp(-max_delta, max_delta);

        // Drive: power-limited rimpull on the rear axle.
        let v_abs = v.abs().max(0.5);
        let drive = act.throttle.clamp(0.0, 1.0)
            * spec.max_tractive_force_n.min(spec.drive_power_w / v_abs);
        let drive = if act.reverse { -drive * 0.5 } else { drive };
        // Braking: retarder first, service brakes for the rest; rolling
        // resistance always.
        let retard = spec.max_retarder_force_n.min(spec.retarder_power_w / v_abs);
        let brake_force = act.brake.clamp(0.0, 1.0) * (retard + spec.max_service_brake_force_n);
        let braking = act.brake > 0.0 || drive == 0.0;

        for (i, w) in self.controller.wheels_mut().iter_mut().enumerate() {
            let front = i < 2;
            let (mu, rr) = self.grip[i];
            w.friction_slip = mu;
            let rolling = rr * weight;
            w.steering = if front { self.steer_angle } else { 0.0 };
            if braking {
                w.engine_force = 0.0;
                // The controller's brake is an impulse bound per step.
                w.brake = (brake_force + rolling) / 4.0 * dt;
            } else {
                w.brake = 0.0;
                let rr = rolling / 4.0 * v.signum();
                w.engine_force = if front { -rr } else { drive / 2.0 - rr };
            }
        }
        let filter = QueryFilter::default().exclude_rigid_body(self.body);
        let queries = world.broad_phase.as_query_pipeline_mut(
            world.narrow_phase.query_dispatcher(),
            &mut world.bodies,
            &mut world.colliders,
            filter,
        );
        let before: Vec<f32> = self
            .controller
            .wheels()
            .iter()
            .map(|w| w.rotation)
            .collect();
        self.controller.update_vehicle(dt, queries);
        for ((rate, w), b) in self
            .spin_rates
            .iter_mut()
            .zip(self.controller.wheels())
            .zip(before)
        {
            *rate = (w.rotation - b) / dt;
        }
        world.step();
        let v_new = self.speed(world);
        self.accel = (v_new - self.prev_speed) / dt;
        self.prev_speed = v_new;
    }

    /// The `user_data` of every collider the chassis box touches (0 is the
    /// terrain; see `traffic::agent_of_user_data`).
    pub fn touching(&self, world: &PhysicsWorld) -> Vec<u128> {
        world
            .narrow_phase
            .contact_pairs_with(self.collider)
            .filter(|p| p.has_any_active_contact())
            .map(|p| {
                let other = if p.collider1 == self.collider {
                    p.collider2
                } else {
                    p.collider1
                };
                world.colliders.get(other).map_or(0, |c| c.user_data)
            })
            .collect()
    }

    /// Whether the chassis box touches anything (terrain, berm, machines).
    pub fn in_collision(&self, world: &PhysicsWorld) -> bool {
        world
            .narrow_phase
            .contact_pairs_with(self.collider)
            .any(|p| p.has_any_active_contact())
    }
}
