//! Scoring one episode from its log: route completion, infractions with
//! their penalties, Driving Score and success, as CARLA's leaderboard and
//! Bench2Drive compute them, with the mine's rules; plus efficiency,
//! comfort and the smallest time-to-collision.
//!
//! Everything is derived from the MCAP log (`/sim/ego`, `/sim/navigation`,
//! `/sim/route`, `/sim/events`, `/sim/status`, `/gt/agents`): the log is the
//! source of truth, so any score can be recomputed and traced to a moment of
//! the recording. `Trace` is the part of a log scoring reads; unit tests
//! build traces by hand.

use std::path::Path;

use mineloop_protocol::decode;
use mineloop_protocol::v1::{self, Termination};
use serde::{Deserialize, Serialize};

/// Tolerance over the zone's speed limit before it is speeding: 10 %.
pub const OVERSPEED_TOLERANCE: f64 = 0.10;
/// Speeding shorter than this is not counted (s).
pub const OVERSPEED_MIN_S: f64 = 1.0;
/// Farther than this from the route is a route deviation (m), as CARLA's
/// `InRouteTest`.
pub const DEVIATION_M: f64 = 30.0;
/// Wrong-side driving shorter than this is not counted (s).
pub const WRONG_SIDE_MIN_S: f64 = 2.0;
/// Passing a static obstacle through the other lane is allowed from this
/// far before it to this far after it (m along the route).
pub const PASS_WINDOW_M: (f64, f64) = (80.0, 60.0);
/// No metre of progress for this long is "blocked" (s).
pub const BLOCKED_S: f64 = 90.0;
/// A time-to-collision below this is an infraction (s).
pub const MIN_TTC_S: f64 = 1.5;
/// The ego truck's footprint (length, width) and where its box centre is
/// ahead of the pose origin: the simulator's default truck.
pub const EGO_BOX: (f64, f64, f64) = (13.0, 7.6, 2.95);

/// An infraction kind. Its penalty multiplies the Driving Score once per
/// occurrence.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InfractionKind {
    /// Contact with a haul truck or a light vehicle.
    CollisionVehicle,
    /// Contact with a static obstacle (boulder, broken-down truck).
    CollisionStatic,
    /// Contact with a berm, a highwall or the ground beside the road.
    CollisionTerrain,
    /// The truck left the carriageway.
    OffRoad,
    /// The truck entered a region closed to it: a work zone, a no-go area.
    ClosedZone,
    /// The truck entered a junction ahead of a machine with the right of
    /// way over it (the simulator's `FAILED_TO_YIELD` event).
    FailedToYield,
    /// The truck went farther than `DEVIATION_M` from its route.
    RouteDeviation,
    /// Faster than the zone's limit plus `OVERSPEED_TOLERANCE` for at least
    /// `OVERSPEED_MIN_S`.
    Overspeed,
    /// In the oncoming lane for at least `WRONG_SIDE_MIN_S`, other than to
    /// pass a static obstacle.
    WrongSide,
    /// No progress for `BLOCKED_S`.
    Blocked,
    /// A time-to-collision under `MIN_TTC_S` with a machine in the path.
    LowTtc,
}

impl InfractionKind {
    /// Every kind, in table order.
    pub const ALL: [InfractionKind; 11] = [
        InfractionKind::CollisionVehicle,
        InfractionKind::CollisionStatic,
        InfractionKind::CollisionTerrain,
        InfractionKind::OffRoad,
        InfractionKind::ClosedZone,
        InfractionKind::FailedToYield,
        InfractionKind::RouteDeviation,
        InfractionKind::Overspeed,
        InfractionKind::WrongSide,
        InfractionKind::Blocked,
        InfractionKind::LowTtc,
    ];

    /// The Driving Score's factor per occurrence. The collision factors are
    /// CARLA's (vehicle 0.60, static 0.65); the others are the mine's.
    pub fn penalty(self) -> f64 {
        match self {
            InfractionKind::CollisionVehicle => 0.60,
            InfractionKind::CollisionStatic => 0.65,
            InfractionKind::CollisionTerrain => 0.65,
            InfractionKind::OffRoad => 0.70,
            InfractionKind::ClosedZone => 0.65,
            InfractionKind::FailedToYield => 0.70,
            InfractionKind::RouteDeviation => 0.70,
            InfractionKind::Overspeed => 0.90,
            InfractionKind::WrongSide => 0.80,
            InfractionKind::Blocked => 0.70,
            InfractionKind::LowTtc => 0.90,
        }
    }

    /// The kebab-case name, as in the results file.
    pub fn name(self) -> String {
        serde_json::to_value(self)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default()
    }
}

/// One infraction, traceable to a moment of the log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Infraction {
    /// What.
    pub kind: InfractionKind,
    /// Simulation time it started (s) and its tick.
    pub t_s: f64,
    /// Tick it started.
    pub tick: u64,
    /// Ego position then (world frame, m).
    pub x: f64,
    /// Ego position then (world frame, m).
    pub y: f64,
    /// What happened, for people.
    pub detail: String,
}

/// An agent's box at one tick, in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentBox {
    /// The agent's id.
    pub id: u32,
    /// Boulder or broken-down truck.
    pub is_static: bool,
    /// Centre (m).
    pub x: f64,
    /// Centre (m).
    pub y: f64,
    /// Heading (rad).
    pub yaw: f64,
    /// Length and width (m).
    pub size: (f64, f64),
    /// World velocity (m/s).
    pub v: (f64, f64),
}

/// What scoring needs of one tick.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sample {
    /// Tick.
    pub tick: u64,
    /// Simulation time (s).
    pub t: f64,
    /// Ego pose origin (m) and heading (rad).
    pub x: f64,
    /// Ego y (m).
    pub y: f64,
    /// Ego heading (rad).
    pub yaw: f64,
    /// Ego speed (m/s).
    pub speed: f64,
    /// Longitudinal acceleration (m/s^2).
    pub accel: f64,
    /// Yaw rate (rad/s).
    pub yaw_rate: f64,
    /// Progress along the route (m).
    pub progress: f64,
    /// The zone's speed limit (m/s).
    pub limit: f64,
    /// Distance left of the route (m).
    pub lateral: f64,
    /// Where the other lane starts, left of the route (m; negative when it
    /// is to the right); `None` on a one-lane road.
    pub centreline: Option<f64>,
    /// Agents at this tick.
    pub agents: Vec<AgentBox>,
}

/// A simulator event that scoring reads.
#[derive(Clone, Debug, PartialEq)]
pub struct SimEvent {
    /// Kind.
    pub kind: v1::EventKind,
    /// Tick.
    pub tick: u64,
    /// Simulation time (s).
    pub t: f64,
    /// Ego position (m).
    pub x: f64,
    /// Ego position (m).
    pub y: f64,
    /// Collision subject (`haul-truck`, `berm`, ...).
    pub subject: String,
    /// Detail.
    pub detail: String,
}

/// The part of a log that scoring reads.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// Route length (m).
    pub route_length: f64,
    /// The route's points.
    pub route: Vec<RoutePt>,
    /// The corners of the junction boxes where the route turns.
    pub junctions: Vec<Vec<[f64; 2]>>,
    /// Per tick, in order.
    pub samples: Vec<Sample>,
    /// Simulator events, in order.
    pub events: Vec<SimEvent>,
    /// How the episode ended (`None` when the log has no final status).
    pub termination: Option<Termination>,
    /// The simulator's route completion (0 to 1), when it got that far.
    pub route_completion: Option<f64>,
}

/// The score of one episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeScore {
    /// Route completion (percent).
    pub route_completion: f64,
    /// Product of the penalties of every infraction.
    pub infraction_penalty: f64,
    /// `route_completion * infraction_penalty` (0 to 100).
    pub driving_score: f64,
    /// Route completed, in time, with no infraction.
    pub success: bool,
    /// How it ended (`route-completed`, `collision`, `off-road`, `timeout`,
    /// `policy-unresponsive`, `interrupted`, or `unknown`).
    pub termination: String,
    /// Every infraction, in time order.
    pub infractions: Vec<Infraction>,
    /// Mean speed over mean speed limit (0 to about 1).
    pub efficiency: f64,
    /// Largest |jerk| (m/s^3), from the longitudinal acceleration.
    pub max_jerk: f64,
    /// Largest |lateral acceleration| (m/s^2), speed times yaw rate.
    pub max_lateral_accel: f64,
    /// Smallest time-to-collision with a machine in the path (s); `None`
    /// when nothing was ever closing in.
    pub min_ttc_s: Option<f64>,
    /// Simulated time (s).
    pub sim_time_s: f64,
}

fn termination_name(t: Option<Termination>) -> String {
    match t {
        Some(Termination::RouteCompleted) => "route-completed",
        Some(Termination::Collision) => "collision",
        Some(Termination::OffRoad) => "off-road",
        Some(Termination::Timeout) => "timeout",
        Some(Termination::PolicyUnresponsive) => "policy-unresponsive",
        Some(Termination::Interrupted) => "interrupted",
        _ => "unknown",
    }
    .to_string()
}

/// A route point: position, heading and distance along.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoutePt {
    /// Position (m).
    pub x: f64,
    /// Position (m).
    pub y: f64,
    /// Heading (rad).
    pub heading: f64,
    /// Distance along the route (m).
    pub s: f64,
}

/// In the box of a junction where the route turns, a machine heading more
/// than this (rad) off the route's direction either way crosses the route:
/// 20 degrees (where a route turns across a lane, that lane's machines
/// cross it at 30 degrees or more).
const JUNCTION_ALONG_MAX: f64 = std::f64::consts::PI / 9.0;

/// Time-to-collision of the ego with `a` at sample `s`, along the route:
/// `a` must be in the ego's path (its footprint across the route overlaps
/// the ego's, wherever the ego drives, its own lane or the other while
/// passing) and ahead, and they must be closing in. Measured along the
/// route, so machines in the other lane on a bend do not count, as a
/// straight-line prediction would have them; nor do machines moving across
/// the route (more across it than along it; in the box of one of the
/// `junctions` where it turns, more than [`JUNCTION_ALONG_MAX`] off it).
fn ttc(route: &[RoutePt], junctions: &[Vec<[f64; 2]>], s: &Sample, a: &AgentBox) -> Option<f64> {
    let (len, width, centre) = EGO_BOX;
    if route.len() < 2 {
        return None;
    }
    let lo = route.partition_point(|p| p.s < s.progress - 20.0);
    let hi = route.partition_point(|p| p.s < s.progress + 250.0);
    let d2 = |p: &RoutePt| (p.x - a.x).powi(2) + (p.y - a.y).powi(2);
    let rp = route[lo..hi.max(lo + 1).min(route.len())]
        .iter()
        .min_by(|p, q| d2(p).total_cmp(&d2(q)))?;
    let (c, sn) = (rp.heading.cos(), rp.heading.sin());
    let (dx, dy) = (a.x - rp.x, a.y - rp.y);
    let along = rp.s + c * dx + sn * dy;
    let lateral = -sn * dx + c * dy;
    if d2(rp) > 60.0 * 60.0 {
        return None;
    }
    let (half_long, half_lat) =
        mineloop_protocol::footprint_half_extents(a.size.0, a.size.1, a.yaw - rp.heading);
    // The ego's front face, where a collision ahead would be: the pose
    // origin is the rear axle, so a truck changing lanes has its front
    // already (or still) farther across than its lateral offset says.
    let here = route[route
        .partition_point(|p| p.s < s.progress)
        .min(route.len() - 1)];
    let yaw_rel = s.yaw - here.heading;
    let front_lateral = s.lateral + (centre + len / 2.0) * yaw_rel.sin();
    let front_half = width / 2.0 * yaw_rel.cos().abs();
    if (lateral - front_lateral).abs() > half_lat + front_half + 0.5 {
        return None;
    }
    let gap = along - half_long - (s.progress + centre + len / 2.0);
    // A machine moving across the route (a junction's crossing traffic) is
    // not on a course along it: the junction's right of way judges it. So
    // is one in the box of a junction where the route turns, heading more
    // than `JUNCTION_ALONG_MAX` off the route (a lane the turn crosses).
    let (v_along, v_across) = (c * a.v.0 + sn * a.v.1, -sn * a.v.0 + c * a.v.1);
    let in_box = junctions
        .iter()
        .any(|ring| mineloop_sim::regions::ring_contains(ring, a.x, a.y));
    let max_ratio = if in_box {
        JUNCTION_ALONG_MAX.tan()
    } else {
        1.0
    };
    if v_across.abs() > v_along.abs() * max_ratio {
        return None;
    }
    let closing = s.speed - v_along;
    (gap > 0.0 && closing > 0.1).then(|| gap / closing)
}

/// Scores a trace.
pub fn score(trace: &Trace) -> EpisodeScore {
    let mut infractions = Vec::new();
    let at = |s: &Sample, kind, detail: String| Infraction {
        kind,
        t_s: s.t,
        tick: s.tick,
        x: s.x,
        y: s.y,
        detail,
    };
    for e in &trace.events {
        let kind = match e.kind {
            v1::EventKind::Collision => match e.subject.as_str() {
                "haul-truck" | "light-vehicle" | "excavator" | "wheel-loader" => {
                    InfractionKind::CollisionVehicle
                }
                "boulder" | "broken-down-truck" | "cone" | "fallen-material" => {
                    InfractionKind::CollisionStatic
                }
                _ => InfractionKind::CollisionTerrain,
            },
            v1::EventKind::OffRoad => InfractionKind::OffRoad,
            v1::EventKind::ClosedZone => InfractionKind::ClosedZone,
            v1::EventKind::FailedToYield => InfractionKind::FailedToYield,
            _ => continue,
        };
        infractions.push(Infraction {
            kind,
            t_s: e.t,
            tick: e.tick,
            x: e.x,
            y: e.y,
            detail: e.detail.clone(),
        });
    }

    // Stretches: (start index, condition held) per rule.
    let mut overspeed: Option<usize> = None;
    let mut wrong: Option<usize> = None;
    let mut deviating = false;
    let mut last_progress = (0usize, f64::NEG_INFINITY);
    let mut blocked_reported = false;
    let mut min_ttc: Option<(f64, usize)> = None;
    let n = trace.samples.len();
    for (i, s) in trace.samples.iter().enumerate() {
        let last = i + 1 == n;
        // Speeding.
        let fast = s.limit > 0.0 && s.speed > s.limit * (1.0 + OVERSPEED_TOLERANCE);
        match (overspeed, fast && !last) {
            (None, true) => overspeed = Some(i),
            (Some(k), false) => {
                let from = &trace.samples[k];
                if s.t - from.t >= OVERSPEED_MIN_S {
                    let peak = trace.samples[k..=i]
                        .iter()
                        .map(|p| (p.speed, p.limit))
                        .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
                    infractions.push(at(
                        from,
                        InfractionKind::Overspeed,
                        format!(
                            "{:.1} km/h in a {:.0} km/h zone for {:.1} s",
                            peak.0 * 3.6,
                            peak.1 * 3.6,
                            s.t - from.t
                        ),
                    ));
                }
                overspeed = None;
            }
            _ => {}
        }
        // Wrong side: the ego's centre past the road's centreline, unless
        // passing a static obstacle.
        let box_centre = (s.x + EGO_BOX.2 * s.yaw.cos(), s.y + EGO_BOX.2 * s.yaw.sin());
        let passing = s.agents.iter().any(|a| {
            if !a.is_static {
                return false;
            }
            let (dx, dy) = (a.x - box_centre.0, a.y - box_centre.1);
            let along = dx * s.yaw.cos() + dy * s.yaw.sin();
            along > -PASS_WINDOW_M.1 && along < PASS_WINDOW_M.0 && dx.hypot(dy) < PASS_WINDOW_M.0
        });
        let over = match s.centreline {
            Some(c) if c > 0.0 => s.lateral > c,
            Some(c) => s.lateral < c,
            None => false,
        };
        match (wrong, over && !passing && !last) {
            (None, true) => wrong = Some(i),
            (Some(k), false) => {
                let from = &trace.samples[k];
                if s.t - from.t >= WRONG_SIDE_MIN_S {
                    infractions.push(at(
                        from,
                        InfractionKind::WrongSide,
                        format!("in the oncoming lane for {:.1} s", s.t - from.t),
                    ));
                }
                wrong = None;
            }
            _ => {}
        }
        // Route deviation, once per excursion.
        if s.lateral.abs() > DEVIATION_M {
            if !deviating {
                infractions.push(at(
                    s,
                    InfractionKind::RouteDeviation,
                    format!("{:.1} m from the route", s.lateral.abs()),
                ));
            }
            deviating = true;
        } else {
            deviating = false;
        }
        // Blocked: no metre of progress for BLOCKED_S.
        if s.progress > last_progress.1 + 1.0 {
            last_progress = (i, s.progress);
        } else if !blocked_reported
            && s.t - trace.samples[last_progress.0].t >= BLOCKED_S
            && s.progress < trace.route_length - 2.0
        {
            let from = &trace.samples[last_progress.0];
            infractions.push(at(
                from,
                InfractionKind::Blocked,
                format!(
                    "no progress for {BLOCKED_S:.0} s at s = {:.0} m",
                    s.progress
                ),
            ));
            blocked_reported = true;
        }
        // Time-to-collision.
        for a in &s.agents {
            if let Some(t) = ttc(&trace.route, &trace.junctions, s, a)
                && min_ttc.is_none_or(|(m, _)| t < m)
            {
                min_ttc = Some((t, i));
            }
        }
    }
    if let Some((t, i)) = min_ttc
        && t < MIN_TTC_S
    {
        infractions.push(at(
            &trace.samples[i],
            InfractionKind::LowTtc,
            format!("time-to-collision {t:.2} s"),
        ));
    }
    infractions.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));

    let completed = trace.termination == Some(Termination::RouteCompleted);
    let progress = trace
        .samples
        .iter()
        .map(|s| s.progress)
        .fold(0.0f64, f64::max);
    let rc = if completed {
        1.0
    } else {
        trace
            .route_completion
            .unwrap_or(progress / trace.route_length.max(1e-9))
            .clamp(0.0, 1.0)
    };
    let penalty: f64 = infractions.iter().map(|i| i.kind.penalty()).product();
    let (speed_sum, limit_sum) = trace
        .samples
        .iter()
        .fold((0.0, 0.0), |(a, b), s| (a + s.speed.max(0.0), b + s.limit));
    let mut max_jerk = 0.0f64;
    for w in trace.samples.windows(2) {
        let dt = w[1].t - w[0].t;
        if dt > 0.0 {
            max_jerk = max_jerk.max(((w[1].accel - w[0].accel) / dt).abs());
        }
    }
    let max_lat = trace
        .samples
        .iter()
        .map(|s| (s.speed * s.yaw_rate).abs())
        .fold(0.0, f64::max);
    EpisodeScore {
        route_completion: 100.0 * rc,
        infraction_penalty: penalty,
        driving_score: 100.0 * rc * penalty,
        success: completed && infractions.is_empty(),
        termination: termination_name(trace.termination),
        infractions,
        efficiency: if limit_sum > 0.0 {
            speed_sum / limit_sum
        } else {
            0.0
        },
        max_jerk,
        max_lateral_accel: max_lat,
        min_ttc_s: min_ttc.map(|(t, _)| t),
        sim_time_s: trace.samples.last().map_or(0.0, |s| s.t),
    }
}

/// A log that cannot be scored.
#[derive(Debug, thiserror::Error)]
pub enum ScoreError {
    /// The log could not be read.
    #[error(transparent)]
    Read(#[from] mineloop_recorder::InfoError),
    /// The log lacks what scoring needs.
    #[error("{path}: {message}")]
    Incomplete {
        /// The log.
        path: String,
        /// What is missing.
        message: String,
    },
}

/// Where the other lane starts at route distance `s`: the value of the last
/// route point at or before it (the first point's before the route).
fn centreline_at(points: &[(f64, Option<f64>)], s: f64) -> Option<f64> {
    let k = points.partition_point(|c| c.0 <= s);
    points.get(k.saturating_sub(1)).and_then(|c| c.1)
}

/// Reads the trace of the log at `path`. A log cut short (its recorder
/// died) is read up to its damage; the episode then has no final status and
/// counts as not completed.
pub fn trace_of_log(path: &Path) -> Result<Trace, ScoreError> {
    let (messages, _damage) = mineloop_recorder::read_messages_lenient(path)?;
    let incomplete = |message: &str| ScoreError::Incomplete {
        path: path.display().to_string(),
        message: message.to_string(),
    };
    let mut trace = Trace::default();
    // Where the other lane starts at each route point, by route distance:
    // the carriageway widens on curves, and the lanes with it.
    let mut centreline: Vec<(f64, Option<f64>)> = Vec::new();
    let mut agents: Option<(u64, Vec<AgentBox>)> = None;
    let mut pending: Option<Sample> = None;
    let ns = |t: u64| t as f64 * 1e-9;
    for m in &messages {
        match m.topic.as_str() {
            "/sim/route" => {
                if let Ok(r) = decode::<v1::Route>(&m.data) {
                    trace.route_length = r.length_m;
                    trace.junctions = r
                        .junctions
                        .iter()
                        .filter(|j| j.turns)
                        .map(|j| j.corners.iter().map(|c| [c.x, c.y]).collect())
                        .collect();
                    trace.route = r
                        .points
                        .iter()
                        .zip(mineloop_protocol::route_headings(&r))
                        .map(|(p, heading)| {
                            let q = p.position.unwrap_or_default();
                            RoutePt {
                                x: q.x,
                                y: q.y,
                                heading,
                                s: p.s,
                            }
                        })
                        .collect();
                    centreline = r
                        .points
                        .iter()
                        .map(|p| {
                            // The road's centreline sits a lane's half width
                            // to the side with the other lane.
                            let c = if p.left_width > p.right_width + 1e-6 {
                                Some(p.half_width)
                            } else if p.right_width > p.left_width + 1e-6 {
                                Some(-p.half_width)
                            } else {
                                None
                            };
                            (p.s, c)
                        })
                        .collect();
                }
            }
            "/gt/agents" => {
                if let Ok(a) = decode::<v1::AgentStates>(&m.data) {
                    let tick = a.stamp.as_ref().map_or(0, |s| s.tick);
                    let boxes = a
                        .agents
                        .iter()
                        .filter_map(|a| {
                            let pose = a.pose?;
                            let p = pose.position?;
                            let size = a.size?;
                            let v = a.velocity_world.unwrap_or_default();
                            Some(AgentBox {
                                id: a.id,
                                is_static: mineloop_protocol::is_static_agent(a),
                                x: p.x,
                                y: p.y,
                                yaw: mineloop_protocol::yaw_of(
                                    &pose.orientation.unwrap_or_default(),
                                ),
                                size: (size.x, size.y),
                                v: (v.x, v.y),
                            })
                        })
                        .collect();
                    agents = Some((tick, boxes));
                }
            }
            "/sim/ego" => {
                if let Ok(e) = decode::<v1::EgoState>(&m.data) {
                    let tick = e.stamp.as_ref().map_or(0, |s| s.tick);
                    let pose = e.pose.unwrap_or_default();
                    let p = pose.position.unwrap_or_default();
                    if let Some(done) = pending.take() {
                        trace.samples.push(done);
                    }
                    pending = Some(Sample {
                        tick,
                        t: ns(m.log_time),
                        x: p.x,
                        y: p.y,
                        yaw: e.yaw,
                        speed: e.speed,
                        accel: e.acceleration,
                        yaw_rate: e.angular_velocity_world.map_or(0.0, |w| w.z),
                        centreline: centreline.first().and_then(|c| c.1),
                        ..Default::default()
                    });
                }
            }
            "/sim/navigation" => {
                if let (Ok(n), Some(s)) = (decode::<v1::NavigationCommand>(&m.data), &mut pending) {
                    s.progress = n.progress_m;
                    s.limit = n.speed_limit;
                    s.lateral = n.lateral_offset;
                    s.centreline = centreline_at(&centreline, n.progress_m);
                }
            }
            "/sim/events" => {
                if let Ok(e) = decode::<v1::EpisodeEvent>(&m.data) {
                    let p = e.position.unwrap_or_default();
                    trace.events.push(SimEvent {
                        kind: e.kind(),
                        tick: e.stamp.as_ref().map_or(0, |s| s.tick),
                        t: ns(m.log_time),
                        x: p.x,
                        y: p.y,
                        subject: e.subject,
                        detail: e.detail,
                    });
                }
            }
            "/sim/status" => {
                if let Ok(s) = decode::<v1::EpisodeStatus>(&m.data)
                    && s.state() == v1::EpisodeState::Finished
                {
                    trace.termination = Some(s.termination());
                    trace.route_completion = Some(s.route_completion);
                }
            }
            _ => {}
        }
        // The agents of a tick are published before its bundle.
        if let (Some(s), Some((tick, boxes))) = (&mut pending, &agents)
            && s.tick == *tick
            && s.agents.is_empty()
        {
            s.agents = boxes.clone();
        }
    }
    if let Some(done) = pending.take() {
        trace.samples.push(done);
    }
    if trace.route_length <= 0.0 {
        return Err(incomplete(
            "no /sim/route message: not a MineLoop episode log",
        ));
    }
    if trace.samples.is_empty() {
        return Err(incomplete("no /sim/ego message: the episode never started"));
    }
    Ok(trace)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight drive along x at `v`, 10 Hz, on a route of `len` m.
    fn drive(len: f64, v: f64, secs: f64) -> Trace {
        let samples = (0..=(secs * 10.0) as u64)
            .map(|k| {
                let t = k as f64 * 0.1;
                Sample {
                    tick: k,
                    t,
                    x: v * t,
                    speed: v,
                    progress: (v * t).min(len),
                    limit: 10.0,
                    centreline: Some(6.0),
                    ..Default::default()
                }
            })
            .collect();
        Trace {
            junctions: Vec::new(),
            route_length: len,
            route: (0..=len as usize)
                .map(|i| RoutePt {
                    x: i as f64,
                    y: 0.0,
                    heading: 0.0,
                    s: i as f64,
                })
                .collect(),
            samples,
            events: Vec::new(),
            termination: Some(Termination::RouteCompleted),
            route_completion: Some(1.0),
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn the_other_lane_starts_where_the_route_point_at_the_progress_says() {
        // A right-hand lane on a 14 m half-width road that widens to 15.2
        // on a curve from 100 m to 200 m: the centreline is the lane's
        // half width to its left.
        let points: Vec<(f64, Option<f64>)> = (0..=300)
            .map(|s| {
                let s = f64::from(s);
                (
                    s,
                    Some(if (100.0..200.0).contains(&s) {
                        7.6
                    } else {
                        7.0
                    }),
                )
            })
            .collect();
        assert_eq!(centreline_at(&points, -5.0), Some(7.0), "before the route");
        assert_eq!(centreline_at(&points, 50.5), Some(7.0));
        assert_eq!(centreline_at(&points, 150.5), Some(7.6), "on the curve");
        assert_eq!(centreline_at(&points, 250.0), Some(7.0));
        assert_eq!(centreline_at(&points, 1e6), Some(7.0), "past the goal");
        assert_eq!(centreline_at(&[(0.0, None)], 3.0), None, "one lane");
        assert_eq!(centreline_at(&[], 3.0), None);
    }

    #[test]
    fn a_clean_completed_route_scores_100_and_succeeds() {
        let s = score(&drive(100.0, 8.0, 12.5));
        assert!(close(s.driving_score, 100.0), "{s:?}");
        assert!(s.success);
        assert!(s.infractions.is_empty());
        assert!(close(s.efficiency, 0.8));
    }

    #[test]
    fn partial_completion_gives_its_fraction() {
        let mut t = drive(200.0, 8.0, 10.0);
        t.termination = Some(Termination::Timeout);
        t.route_completion = None;
        let s = score(&t);
        assert!(close(s.route_completion, 40.0), "{}", s.route_completion);
        assert!(close(s.driving_score, 40.0));
        assert!(!s.success);
        assert_eq!(s.termination, "timeout");
    }

    #[test]
    fn a_collision_with_a_truck_costs_its_penalty_at_its_moment() {
        let mut t = drive(200.0, 8.0, 10.0);
        t.termination = Some(Termination::Collision);
        t.route_completion = Some(0.4);
        t.events.push(SimEvent {
            kind: v1::EventKind::Collision,
            tick: 100,
            t: 10.0,
            x: 80.0,
            y: 0.0,
            subject: "haul-truck".into(),
            detail: "chassis contact with haul-truck 3".into(),
        });
        let s = score(&t);
        assert_eq!(s.infractions.len(), 1);
        assert_eq!(s.infractions[0].kind, InfractionKind::CollisionVehicle);
        assert_eq!(s.infractions[0].tick, 100);
        assert!(close(s.driving_score, 40.0 * 0.60), "{}", s.driving_score);
        assert!(!s.success);
    }

    #[test]
    fn failing_to_yield_at_a_junction_costs_its_penalty_and_the_success() {
        let mut t = drive(200.0, 8.0, 10.0);
        t.events.push(SimEvent {
            kind: v1::EventKind::FailedToYield,
            tick: 120,
            t: 12.0,
            x: 96.0,
            y: 0.0,
            subject: "haul-truck".into(),
            detail: "entered junction-1 at s = 96.0 m ahead of haul-truck 4".into(),
        });
        let s = score(&t);
        assert_eq!(s.infractions.len(), 1);
        assert_eq!(s.infractions[0].kind, InfractionKind::FailedToYield);
        assert_eq!(s.infractions[0].tick, 120);
        assert!(close(s.driving_score, 100.0 * 0.70), "{}", s.driving_score);
        assert!(!s.success);
    }

    #[test]
    fn collisions_are_told_apart_by_what_was_hit() {
        for (subject, kind) in [
            ("light-vehicle", InfractionKind::CollisionVehicle),
            ("boulder", InfractionKind::CollisionStatic),
            ("broken-down-truck", InfractionKind::CollisionStatic),
            ("fallen-material", InfractionKind::CollisionStatic),
            ("wheel-loader", InfractionKind::CollisionVehicle),
            ("berm", InfractionKind::CollisionTerrain),
            ("rock", InfractionKind::CollisionTerrain),
        ] {
            let mut t = drive(100.0, 8.0, 12.5);
            t.events.push(SimEvent {
                kind: v1::EventKind::Collision,
                tick: 5,
                t: 0.5,
                x: 4.0,
                y: 0.0,
                subject: subject.into(),
                detail: String::new(),
            });
            let s = score(&t);
            assert_eq!(s.infractions[0].kind, kind, "{subject}");
            assert!(close(s.infraction_penalty, kind.penalty()));
        }
    }

    #[test]
    fn speeding_counts_once_per_stretch_longer_than_a_second() {
        let mut t = drive(300.0, 8.0, 30.0);
        // 12 m/s in a 10 m/s zone from 5 s to 8 s, and 0.5 s at 12 later.
        for s in &mut t.samples {
            if (5.0..8.0).contains(&s.t) || (20.0..20.5).contains(&s.t) {
                s.speed = 12.0;
            }
        }
        let sc = score(&t);
        let over: Vec<_> = sc
            .infractions
            .iter()
            .filter(|i| i.kind == InfractionKind::Overspeed)
            .collect();
        assert_eq!(over.len(), 1, "{:?}", sc.infractions);
        assert!((over[0].t_s - 5.0).abs() < 0.11);
        assert!(close(sc.infraction_penalty, 0.9));
        // Within the tolerance it is not speeding.
        let mut t = drive(300.0, 10.9, 20.0);
        t.termination = Some(Termination::RouteCompleted);
        assert!(score(&t).infractions.is_empty());
    }

    #[test]
    fn the_oncoming_lane_is_wrong_unless_passing_a_static_obstacle() {
        let mut t = drive(300.0, 8.0, 30.0);
        for s in &mut t.samples {
            if (5.0..9.0).contains(&s.t) {
                s.lateral = 7.0;
            }
        }
        let sc = score(&t);
        assert_eq!(sc.infractions.len(), 1);
        assert_eq!(sc.infractions[0].kind, InfractionKind::WrongSide);
        // The same excursion beside a boulder is a pass.
        for s in &mut t.samples {
            s.agents = vec![AgentBox {
                id: 1,
                is_static: true,
                x: 60.0,
                y: 0.0,
                yaw: 0.0,
                size: (3.0, 3.0),
                v: (0.0, 0.0),
            }];
        }
        let sc = score(&t);
        assert!(
            sc.infractions
                .iter()
                .all(|i| i.kind != InfractionKind::WrongSide),
            "{:?}",
            sc.infractions
        );
        // Left-hand traffic: the other lane is to the right.
        let mut t = drive(300.0, 8.0, 30.0);
        for s in &mut t.samples {
            s.centreline = Some(-6.0);
            if (5.0..9.0).contains(&s.t) {
                s.lateral = -7.0;
            }
        }
        assert_eq!(score(&t).infractions[0].kind, InfractionKind::WrongSide);
    }

    #[test]
    fn standing_still_for_ninety_seconds_is_blocked() {
        let mut t = drive(300.0, 8.0, 120.0);
        for s in &mut t.samples {
            s.progress = s.progress.min(50.0);
        }
        t.termination = Some(Termination::Timeout);
        t.route_completion = None;
        let sc = score(&t);
        let blocked: Vec<_> = sc
            .infractions
            .iter()
            .filter(|i| i.kind == InfractionKind::Blocked)
            .collect();
        assert_eq!(blocked.len(), 1);
        assert!(close(sc.driving_score, 100.0 * 50.0 / 300.0 * 0.7));
    }

    #[test]
    fn closing_in_fast_on_a_machine_is_a_low_ttc() {
        let mut t = drive(300.0, 10.0, 10.0);
        // A stopped truck whose rear is 10 m ahead of the ego's front at
        // 5 s: time-to-collision 1 s.
        for s in &mut t.samples {
            if s.t <= 5.0 + 1e-9 {
                let x = 50.0 + EGO_BOX.2 + EGO_BOX.0 / 2.0 + 10.0 + 6.5;
                s.agents = vec![AgentBox {
                    id: 2,
                    is_static: false,
                    x,
                    y: 0.0,
                    yaw: 0.0,
                    size: (13.0, 7.6),
                    v: (0.0, 0.0),
                }];
            }
        }
        let sc = score(&t);
        let ttc = sc.min_ttc_s.expect("closing in");
        assert!((ttc - 1.0).abs() < 1e-6, "{ttc}");
        assert_eq!(sc.infractions[0].kind, InfractionKind::LowTtc);
        // The same truck in the other lane is not in the path.
        for s in &mut t.samples {
            for a in &mut s.agents {
                a.y = 12.0;
            }
        }
        assert!(score(&t).min_ttc_s.is_none());
        // In the path but crossing it at 62 degrees towards the ego's side
        // (a junction's traffic): not along-route TTC.
        let heading = (180.0f64 + 62.0).to_radians();
        for s in &mut t.samples {
            for a in &mut s.agents {
                a.y = 0.0;
                a.yaw = heading;
                a.v = (9.7 * heading.cos(), 9.7 * heading.sin());
            }
        }
        assert!(score(&t).min_ttc_s.is_none());
        // Coming the other way 30 degrees off the route's line: along it
        // on the road, but in the box of a junction where the route turns,
        // across it (a lane the route turns across there).
        let heading = (180.0f64 + 30.0).to_radians();
        for s in &mut t.samples {
            for a in &mut s.agents {
                a.yaw = heading;
                a.v = (5.0 * heading.cos(), 5.0 * heading.sin());
            }
        }
        assert!(score(&t).min_ttc_s.is_some());
        let x = t.samples[0].agents[0].x;
        t.junctions = vec![vec![
            [x - 15.0, -15.0],
            [x + 15.0, -15.0],
            [x + 15.0, 15.0],
            [x - 15.0, 15.0],
        ]];
        assert!(score(&t).min_ttc_s.is_none());
    }

    #[test]
    fn penalties_multiply() {
        let mut t = drive(100.0, 8.0, 12.5);
        for (k, subject) in [(10, "berm"), (20, "boulder")] {
            t.events.push(SimEvent {
                kind: v1::EventKind::Collision,
                tick: k,
                t: k as f64 / 10.0,
                x: 0.0,
                y: 0.0,
                subject: subject.into(),
                detail: String::new(),
            });
        }
        t.events.push(SimEvent {
            kind: v1::EventKind::OffRoad,
            tick: 30,
            t: 3.0,
            x: 0.0,
            y: 0.0,
            subject: String::new(),
            detail: String::new(),
        });
        let s = score(&t);
        assert!(close(s.infraction_penalty, 0.65 * 0.65 * 0.70));
        assert!(close(s.driving_score, 100.0 * 0.65 * 0.65 * 0.70));
        assert_eq!(s.infractions.len(), 3);
    }
}
