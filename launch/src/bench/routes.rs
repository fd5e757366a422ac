//! The versioned route set: data files under `launch/routes/`, one route a
//! table, each a scenario (base scenario, seed, task, traffic, weather,
//! obstacle, ramp, time limit) in a split. Splits use disjoint seeds, and a
//! seed is the whole map, so a planner is tested on mines it never saw.

use std::path::Path;

use mineloop_sim::scenario::{
    AreaSpec, JunctionArms, JunctionPriority, JunctionSpec, ObstacleKind, ObstacleSpec,
    RampDirection, RoadCondition, RouteTurn, Scenario, StockpileCorner, StockpileSpec,
    WorkZoneSpec,
};
use mineloop_sim::weather::WeatherSpec;
use serde::{Deserialize, Serialize};

/// The route set shipped with MineLoop.
pub const BUILTIN: &str = include_str!("../../routes/mineloop-v9.toml");
/// Where the built-in set lives in the repository (for messages).
pub const BUILTIN_PATH: &str = "launch/routes/mineloop-v9.toml";

/// A route set file.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RouteSet {
    /// Version name; results record it, and resuming checks it.
    pub version: String,
    /// The routes.
    pub route: Vec<RouteSpec>,
}

/// One benchmark route.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RouteSpec {
    /// Unique id.
    pub id: String,
    /// `train`, `val` or `test`.
    pub split: String,
    /// What it tests (`haul-road`, `obstacle-boulder`, ...).
    pub task: String,
    /// Base scenario (built-in name).
    pub base: String,
    /// Map and episode seed.
    pub seed: u64,
    /// `clear`, or `KIND:INTENSITY` (dust, fog, rain, night).
    pub weather: String,
    /// Route length (m); the base's when absent.
    #[serde(default)]
    pub length_m: Option<f64>,
    /// Machines per km coming the other way.
    pub oncoming_per_km: f64,
    /// Machines per km ahead in the ego's lane.
    pub same_direction_per_km: f64,
    /// `none`, `boulder`, `broken-down-truck`, `wheel-loader` or
    /// `fallen-material`, in the ego's lane.
    #[serde(default = "none")]
    pub obstacle: String,
    /// Where the obstacle stands, as a fraction of the route.
    #[serde(default = "default_obstacle_at")]
    pub obstacle_at: f64,
    /// Where a work zone closes the ego's lane, as a fraction of the
    /// route (the closure's start; its cone taper lies before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub work_zone_at: Option<f64>,
    /// Length of that closure (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub work_zone_m: Option<f64>,
    /// The route starts in a loading area, beside the excavator at the
    /// face (the scenario's default pad).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub loading_area: bool,
    /// The route ends at the dump point of a dumping area, short of the
    /// dump-edge berm (the scenario's default pad).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub dumping_area: bool,
    /// Where a crossroads crosses the route, as a fraction of it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub junction_at: Option<f64>,
    /// Who has the right of way there: `haul-road` (the ego's road),
    /// `crossing`, or `none` (the machines' ranks decide); the base
    /// scenario's when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub junction_priority: Option<String>,
    /// Which arms the junction's crossing road has: `both` (a crossroads),
    /// `left` or `right` (a T-junction); the base scenario's when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub junction_arms: Option<String>,
    /// Which way the ego takes at the junction: `straight`, `left` or
    /// `right` (onto the crossing road); the base scenario's when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub route_turn: Option<String>,
    /// On a road with several junctions, the one the ego turns at
    /// (`junction-2`); the first when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub route_junction: Option<String>,
    /// Machines per km in each lane of the crossing road.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub crossing_per_km: f64,
    /// Where a stockpile stands beside the road, as a fraction of the
    /// road's length (its centre), with `stockpile_lateral_m`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stockpile_at: Option<f64>,
    /// Its centre's offset from the road's centreline, positive to the
    /// left (m); the scenario's default radius (16 m) and height (9 m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stockpile_lateral_m: Option<f64>,
    /// In place of those two: a stockpile in the junction's corner before
    /// its box, `left` or `right` of the route, as near the box as it fits
    /// (the scenario's `stockpile[0].corner`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stockpile_corner: Option<String>,
    /// `ascent` or `descent`.
    #[serde(default)]
    pub ramp: Option<String>,
    /// Steepest ramp grade; the base's when absent.
    #[serde(default)]
    pub max_grade: Option<f64>,
    /// Speed limit on the ramp (km/h).
    #[serde(default)]
    pub ramp_speed_limit_kmh: Option<f64>,
    /// Payload (kg); the base's when absent.
    #[serde(default)]
    pub payload_kg: Option<f64>,
    /// `dry`, `wet`, `muddy` or `loose-gravel`; the base's when absent.
    #[serde(default)]
    pub road_condition: Option<String>,
    /// Time limit (s).
    pub time_limit_s: f64,
}

fn none() -> String {
    "none".into()
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn default_obstacle_at() -> f64 {
    0.6
}

/// A route set that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RouteError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a route set.
    #[error("{origin}: {message}")]
    Parse {
        /// The file.
        origin: String,
        /// Why (names the field).
        message: String,
    },
    /// A route is not valid.
    #[error("{origin}: route {id:?}: {message}")]
    Invalid {
        /// The file.
        origin: String,
        /// The route.
        id: String,
        /// Why (names the field).
        message: String,
    },
}

/// The splits a route may be in.
pub const SPLITS: [&str; 3] = ["train", "val", "test"];

impl RouteSet {
    /// The built-in route set.
    pub fn builtin() -> Result<RouteSet, RouteError> {
        RouteSet::parse(BUILTIN, BUILTIN_PATH)
    }

    /// Loads a route set file, or the built-in set for `None`.
    pub fn load(path: Option<&Path>) -> Result<RouteSet, RouteError> {
        match path {
            None => RouteSet::builtin(),
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|source| RouteError::Io {
                    path: p.display().to_string(),
                    source,
                })?;
                RouteSet::parse(&text, &p.display().to_string())
            }
        }
    }

    /// Parses and checks a route set: unique ids, known splits, splits with
    /// disjoint seeds, and every route a valid scenario.
    pub fn parse(text: &str, origin: &str) -> Result<RouteSet, RouteError> {
        let set: RouteSet = toml::from_str(text).map_err(|e| RouteError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let mut ids = std::collections::HashSet::new();
        let mut seed_split: std::collections::HashMap<u64, &str> = Default::default();
        for r in &set.route {
            let bad = |message: String| RouteError::Invalid {
                origin: origin.to_string(),
                id: r.id.clone(),
                message,
            };
            if !ids.insert(r.id.as_str()) {
                return Err(bad("id: used twice".into()));
            }
            if r.id.is_empty()
                || !r
                    .id
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
            {
                return Err(bad("id: use [A-Za-z0-9_-]".into()));
            }
            if !SPLITS.contains(&r.split.as_str()) {
                return Err(bad(format!(
                    "split: {:?} is not one of {}",
                    r.split,
                    SPLITS.join(", ")
                )));
            }
            if let Some(other) = seed_split.insert(r.seed, r.split.as_str())
                && other != r.split
            {
                return Err(bad(format!(
                    "seed: {} is also used in split {other}; splits must not share maps",
                    r.seed
                )));
            }
            r.scenario().map_err(bad)?;
        }
        Ok(set)
    }

    /// The routes of `split`, in file order.
    pub fn split(&self, split: &str) -> Vec<&RouteSpec> {
        self.route.iter().filter(|r| r.split == split).collect()
    }
}

impl RouteSpec {
    /// The scenario this route runs: its base with the route's settings.
    pub fn scenario(&self) -> Result<Scenario, String> {
        let mut s = Scenario::load(&self.base).map_err(|e| format!("base: {e}"))?;
        s.name = self.id.clone();
        s.seed = self.seed;
        s.weather = WeatherSpec::parse_cli(&self.weather).map_err(|e| format!("weather: {e}"))?;
        if let Some(l) = self.length_m {
            s.road.length_m = l;
        }
        s.traffic.oncoming_per_km = self.oncoming_per_km;
        s.traffic.same_direction_per_km = self.same_direction_per_km;
        if let Some(r) = &self.ramp {
            s.road.ramp = match r.as_str() {
                "ascent" => RampDirection::Ascent,
                "descent" => RampDirection::Descent,
                other => return Err(format!("ramp: {other:?} is not ascent or descent")),
            };
        }
        if let Some(g) = self.max_grade {
            s.road.max_grade = g;
        }
        s.road.ramp_speed_limit_kmh = self.ramp_speed_limit_kmh.or(s.road.ramp_speed_limit_kmh);
        if let Some(p) = self.payload_kg {
            s.vehicle.payload_kg = p;
        }
        if let Some(c) = &self.road_condition {
            s.road.condition = match c.as_str() {
                "dry" => RoadCondition::Dry,
                "wet" => RoadCondition::Wet,
                "muddy" => RoadCondition::Muddy,
                "loose-gravel" => RoadCondition::LooseGravel,
                other => return Err(format!("road_condition: {other:?} is unknown")),
            };
        }
        s.episode.time_limit_s = self.time_limit_s;
        let kind = match self.obstacle.as_str() {
            "none" => None,
            "boulder" => Some(ObstacleKind::Boulder),
            "broken-down-truck" => Some(ObstacleKind::BrokenDownTruck),
            "wheel-loader" => Some(ObstacleKind::WheelLoader),
            "fallen-material" => Some(ObstacleKind::FallenMaterial),
            other => {
                return Err(format!(
                    "obstacle: {other:?} is not none, boulder, broken-down-truck, wheel-loader or fallen-material"
                ));
            }
        };
        if !(0.1..=0.9).contains(&self.obstacle_at) {
            return Err("obstacle_at: must be between 0.1 and 0.9".into());
        }
        if let Some(kind) = kind {
            s.obstacle.push(ObstacleSpec {
                kind,
                s_m: self.obstacle_at * s.road.length_m,
                lateral_m: s.road.ego_lane_lateral(),
            });
        }
        if self.loading_area {
            s.loading_area = Some(AreaSpec::default());
        }
        if self.dumping_area {
            s.dumping_area = Some(AreaSpec::default());
        }
        s.traffic.crossing_per_km = self.crossing_per_km;
        if let Some(at) = self.junction_at {
            let base = s
                .junction
                .first()
                .cloned()
                .unwrap_or_else(|| JunctionSpec::new(0.0));
            let priority = match self.junction_priority.as_deref() {
                None => base.priority,
                Some("haul-road") => JunctionPriority::HaulRoad,
                Some("crossing") => JunctionPriority::Crossing,
                Some("none") => JunctionPriority::None,
                Some(other) => {
                    return Err(format!(
                        "junction_priority: {other:?} is not haul-road, crossing or none"
                    ));
                }
            };
            let arms = match self.junction_arms.as_deref() {
                None => base.arms,
                Some("both") => JunctionArms::Both,
                Some("left") => JunctionArms::Left,
                Some("right") => JunctionArms::Right,
                Some(other) => {
                    return Err(format!(
                        "junction_arms: {other:?} is not both, left or right"
                    ));
                }
            };
            s.junction = vec![JunctionSpec {
                s_m: at * s.road.length_m,
                priority,
                arms,
                ..base
            }];
        } else if self.junction_priority.is_some() || self.junction_arms.is_some() {
            return Err("junction_priority and junction_arms: need junction_at".into());
        }
        s.route.turn = match self.route_turn.as_deref() {
            None => s.route.turn,
            Some("straight") => RouteTurn::Straight,
            Some("left") => RouteTurn::Left,
            Some("right") => RouteTurn::Right,
            Some(other) => {
                return Err(format!(
                    "route_turn: {other:?} is not straight, left or right"
                ));
            }
        };
        if self.route_junction.is_some() {
            s.route.junction = self.route_junction.clone();
        }
        match (self.work_zone_at, self.work_zone_m) {
            (Some(at), Some(length_m)) => s.work_zone.push(WorkZoneSpec {
                s_m: at * s.road.length_m,
                length_m,
            }),
            (None, None) => {}
            _ => return Err("work_zone_at and work_zone_m: give both or neither".into()),
        }
        match (self.stockpile_at, self.stockpile_lateral_m) {
            (Some(at), _) if !(0.0..=1.0).contains(&at) => {
                return Err(format!(
                    "stockpile_at = {at}: a fraction of the road's length, 0 to 1"
                ));
            }
            (Some(at), Some(lateral_m)) => s
                .stockpile
                .push(StockpileSpec::new(at * s.road.length_m, lateral_m)),
            (None, None) => {}
            _ => {
                return Err("stockpile_at and stockpile_lateral_m: give both or neither".into());
            }
        }
        if let Some(corner) = &self.stockpile_corner {
            if !s.stockpile.is_empty() {
                return Err(
                    "stockpile_corner places the stockpile itself: give it or stockpile_at, not both"
                        .into(),
                );
            }
            let corner = match corner.as_str() {
                "left" => StockpileCorner::Left,
                "right" => StockpileCorner::Right,
                other => {
                    return Err(format!("stockpile_corner: {other:?} is not left or right"));
                }
            };
            s.stockpile.push(StockpileSpec::in_corner(corner));
        }
        // Round trip through the file format: the same checks as a
        // scenario file, with field names in the message.
        Scenario::parse(&s.to_toml(), &format!("route {}", self.id)).map_err(|e| e.to_string())
    }

    /// The weather's kind, for the report (`clear`, `dust`, ...).
    pub fn weather_kind(&self) -> &str {
        self.weather.split(':').next().unwrap_or("clear")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_builtin_set_is_valid_with_disjoint_splits_and_enough_test_routes() {
        let set = RouteSet::builtin().expect("valid");
        let test = set.split("test");
        assert!(test.len() >= 40, "{} test routes", test.len());
        for split in SPLITS {
            assert!(!set.split(split).is_empty(), "{split}");
        }
        let seeds = |s: &str| -> std::collections::HashSet<u64> {
            set.split(s).iter().map(|r| r.seed).collect()
        };
        assert!(seeds("train").is_disjoint(&seeds("test")));
        assert!(seeds("val").is_disjoint(&seeds("test")));
        assert!(seeds("train").is_disjoint(&seeds("val")));
        // Every task under every weather in the test split.
        let tasks: std::collections::BTreeSet<&str> =
            test.iter().map(|r| r.task.as_str()).collect();
        let weathers: std::collections::BTreeSet<&str> =
            test.iter().map(|r| r.weather_kind()).collect();
        assert!(tasks.len() >= 5, "{tasks:?}");
        assert_eq!(weathers.len(), 5, "{weathers:?}");
        for t in &tasks {
            for w in &weathers {
                assert!(
                    test.iter().any(|r| r.task == *t && r.weather_kind() == *w),
                    "no {t} route in {w}"
                );
            }
        }
    }

    #[test]
    fn a_route_becomes_its_scenario() {
        let set = RouteSet::builtin().expect("valid");
        let r = set
            .route
            .iter()
            .find(|r| r.obstacle == "broken-down-truck")
            .expect("one");
        let s = r.scenario().expect("scenario");
        assert_eq!(s.name, r.id);
        assert_eq!(s.seed, r.seed);
        assert_eq!(s.obstacle.len(), 1);
        assert!((s.obstacle[0].s_m - r.obstacle_at * s.road.length_m).abs() < 1e-9);
        assert_eq!(s.episode.time_limit_s, r.time_limit_s);
        // The junction-turn task's routes turn both ways.
        let turns: std::collections::BTreeSet<String> = set
            .route
            .iter()
            .filter(|r| r.task == "junction-turn")
            .map(|r| format!("{:?}", r.scenario().expect("scenario").route.turn))
            .collect();
        assert_eq!(
            turns,
            ["Left", "Right"].map(String::from).into(),
            "{turns:?}"
        );
        // The t-junction-turn task's turn into the arm, on whichever side
        // it lies: both ways over the task.
        let mut sides = std::collections::BTreeSet::new();
        for r in set.route.iter().filter(|r| r.task == "t-junction-turn") {
            let s = r.scenario().expect("scenario");
            let arms = format!("{:?}", s.junction.first().expect("a junction").arms);
            let turn = format!("{:?}", s.route.turn);
            assert_eq!(arms, turn, "{}", r.id);
            sides.insert(turn);
        }
        assert_eq!(sides.len(), 2, "{sides:?}");
        // The network task's routes go straight through both junctions or
        // turn at the second, each way.
        let ways: std::collections::BTreeSet<String> = set
            .route
            .iter()
            .filter(|r| r.task == "network")
            .map(|r| {
                let s = r.scenario().expect("scenario");
                assert_eq!(s.junction.len(), 2, "{}", r.id);
                format!("{:?} {:?}", s.route.turn, s.route.junction)
            })
            .collect();
        assert_eq!(
            ways,
            [
                "Left Some(\"junction-2\")",
                "Right Some(\"junction-2\")",
                "Straight None"
            ]
            .map(String::from)
            .into(),
            "{ways:?}"
        );
    }

    /// Every blind-intersection route's stockpile fits its map: in the
    /// crossroads' corner on the ego's right, before the box, clear of
    /// both roads' berms, and it hides the crossing road's right arm from
    /// the approach where a machine on a collision course would be (as far
    /// from the box as the ego), which the bare terrain leaves in sight.
    #[test]
    fn every_blind_intersection_stockpile_stands_in_the_corner_and_hides_the_right_arm() {
        let set = RouteSet::builtin().expect("valid");
        let routes: Vec<&RouteSpec> = set
            .route
            .iter()
            .filter(|r| r.task == "blind-intersection")
            .collect();
        assert_eq!(routes.len(), 35);
        // Approach distances (m from the crossroads' centre) at which the
        // sight line to the collision-course partner is blocked, summed
        // over the routes: with the stockpile, without it.
        const STEP_M: f64 = 5.0;
        let mut hidden_m = [0.0f64; 2];
        let mut least_m = f64::INFINITY;
        let mut nearest_sum = 0.0;
        for r in routes {
            let mut s = r.scenario().expect("scenario");
            s.lidar.clear();
            s.camera.clear();
            assert_eq!(s.stockpile[0].corner, Some(StockpileCorner::Right));
            let w = mineloop_sim::world::generate(&s, r.seed)
                .unwrap_or_else(|e| panic!("{}: {e}", r.id));
            let pile = w
                .regions
                .all()
                .iter()
                .find(|g| g.id == "stockpile-1")
                .unwrap_or_else(|| panic!("{}: no stockpile", r.id));
            assert!(!pile.kind.traversable(), "{}", r.id);
            let ring = &pile.rings[0];
            let n = ring.len() as f64;
            let (px, py) = (
                ring.iter().map(|p| p[0]).sum::<f64>() / n,
                ring.iter().map(|p| p[1]).sum::<f64>() / n,
            );
            let j = s.junction.first().expect("a junction");
            let on_road = w.road.project(px, py, None);
            assert!(on_road.s < j.s_m, "{}: before the crossroads", r.id);
            assert!(on_road.lateral < 0.0, "{}: on the right", r.id);
            // Its foot clears both roads' berms, and it stands in the
            // corner: within 80 m of the crossroads' centre.
            let centre = w.route().at(j.s_m);
            let x = &w.junctions[0].crossing;
            for line in [&w.road, x] {
                let q = line.points[line.project(px, py, None).index];
                let gap =
                    (q.x - px).hypot(q.y - py) - mineloop_sim::world::road_reach(q.half_width);
                assert!(gap >= 16.0 + 0.9, "{}: {gap} m from a road", r.id);
            }
            let from_centre = (px - centre.x).hypot(py - centre.y);
            assert!(from_centre < 80.0, "{}: {from_centre} m out", r.id);
            let mut bare = s.clone();
            bare.stockpile.clear();
            let wb = mineloop_sim::world::generate(&bare, r.seed).expect("world");
            // The crossing road's arm to the right.
            let c = x.project(centre.x, centre.y, None).s;
            let right = |d: f64| {
                [x.at(c + d), x.at(c - d)].into_iter().find(|p| {
                    let (dx, dy) = (p.x - centre.x, p.y - centre.y);
                    -centre.heading.sin() * dx + centre.heading.cos() * dy < 0.0
                })
            };
            // From the ego's LiDAR (6.9 m up) `d` metres before the centre
            // to a machine's top (3 m) `d` metres out on the right arm.
            let blocked = |w: &mineloop_sim::world::World, d: f64| {
                let eye = w.route().at(j.s_m - d);
                let far = right(d).expect("a point to the right");
                let from = [eye.x, eye.y, w.terrain.height_at(eye.x, eye.y) + 6.9];
                let to = [far.x, far.y, w.terrain.height_at(far.x, far.y) + 3.0];
                let v = [to[0] - from[0], to[1] - from[1], to[2] - from[2]];
                let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                mineloop_sim::raymarch::TerrainRaycaster::new(&w.terrain)
                    .cast(
                        from.map(|v| v as f32),
                        v.map(|v| (v / len) as f32),
                        len as f32,
                    )
                    .is_some()
            };
            let hidden = |w: &mineloop_sim::world::World| {
                (8..=30)
                    .map(|k| f64::from(k) * STEP_M)
                    .filter(|&d| blocked(w, d))
                    .count() as f64
                    * STEP_M
            };
            let (with, without) = (hidden(&w), hidden(&wb));
            // The nearest approach distance at which it is hidden: where
            // it comes back into sight, too near to stop braking
            // comfortably from the approach speed.
            let nearest = (8..=30)
                .map(|k| f64::from(k) * STEP_M)
                .find(|&d| blocked(&w, d))
                .unwrap_or(f64::INFINITY);
            assert!(nearest <= 80.0, "{}: hidden from {nearest} m only", r.id);
            nearest_sum += nearest;
            least_m = least_m.min(with);
            hidden_m[0] += with;
            hidden_m[1] += without;
        }
        // On every route the pile hides the partner over a stretch of the
        // approach; the bare terrain almost never does.
        assert!(
            least_m >= 15.0 && hidden_m[1] <= hidden_m[0] / 10.0,
            "hidden over at least {least_m} m of the approach on each route, {} m in all, \
             and {} m in all without the pile",
            hidden_m[0],
            hidden_m[1]
        );
        eprintln!(
            "hidden over at least {least_m} m of the approach on each route (of 40 to 150 m), \
             {:.1} m on average, down to {:.1} m from the centre on average; without the pile \
             {} m in all",
            hidden_m[0] / 35.0,
            nearest_sum / 35.0,
            hidden_m[1]
        );
    }

    #[test]
    fn bad_routes_are_named_with_their_field() {
        let base = r#"version = "t"
[[route]]
id = "a"
split = "test"
task = "haul-road"
base = "haul-road-short"
seed = 1
weather = "clear"
oncoming_per_km = 1.0
same_direction_per_km = 0.0
time_limit_s = 100.0
"#;
        assert!(RouteSet::parse(base, "t.toml").is_ok());
        for (from, to, field) in [
            ("weather = \"clear\"", "weather = \"snow\"", "weather"),
            ("split = \"test\"", "split = \"dev\"", "split"),
            ("base = \"haul-road-short\"", "base = \"nowhere\"", "base"),
            ("time_limit_s = 100.0", "time_limit_s = -1.0", "time_limit"),
            ("seed = 1", "seed = 1\nobstacle = \"cow\"", "obstacle"),
            ("seed = 1", "seed = 1\ncolour = 3", "colour"),
            ("seed = 1", "seed = 1\nroute_turn = \"back\"", "route_turn"),
            ("seed = 1", "seed = 1\nstockpile_at = 0.4", "stockpile_at"),
            (
                "seed = 1",
                "seed = 1\nstockpile_at = 1.4\nstockpile_lateral_m = -45.0",
                "stockpile_at",
            ),
            (
                "seed = 1",
                "seed = 1\nstockpile_corner = \"behind\"",
                "stockpile_corner",
            ),
            (
                "seed = 1",
                "seed = 1\nstockpile_at = 0.4\nstockpile_lateral_m = -45.0\nstockpile_corner = \"left\"",
                "stockpile_corner",
            ),
            // A corner needs a junction.
            (
                "seed = 1",
                "seed = 1\nstockpile_corner = \"left\"",
                "stockpile[0].corner",
            ),
            (
                "seed = 1",
                "seed = 1\nstockpile_at = 0.4\nstockpile_lateral_m = -5.0",
                "stockpile[0].lateral_m",
            ),
            // A turn needs a junction to turn at.
            ("seed = 1", "seed = 1\nroute_turn = \"left\"", "route.turn"),
        ] {
            let err = RouteSet::parse(&base.replace(from, to), "t.toml").expect_err(field);
            let msg = err.to_string();
            assert!(msg.contains(field) && msg.contains("t.toml"), "{msg}");
        }
        let twice = format!("{base}{}", &base[base.find("[[route]]").unwrap_or(0)..]);
        assert!(
            RouteSet::parse(&twice, "t.toml")
                .expect_err("dup")
                .to_string()
                .contains("twice")
        );
        let leak = format!(
            "{base}{}",
            base[base.find("[[route]]").unwrap_or(0)..]
                .replace("id = \"a\"", "id = \"b\"")
                .replace("split = \"test\"", "split = \"train\"")
        );
        let msg = RouteSet::parse(&leak, "t.toml")
            .expect_err("shared seed")
            .to_string();
        assert!(msg.contains("seed"), "{msg}");
    }
}
