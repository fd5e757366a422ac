//! Scenario files: what world to build, which truck, which sensors and how
//! the episode runs. TOML, every field checked, unknown fields rejected.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// A table or an array of tables (`[junction]` or `[[junction]]`) as a
/// list; written back the same way (one as a table). The element's own
/// errors keep their key and place in the file.
mod one_or_many {
    use serde::de::{self, DeserializeOwned, MapAccess, SeqAccess, Visitor};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<T: Serialize, S: Serializer>(v: &[T], s: S) -> Result<S::Ok, S::Error> {
        match v {
            [one] => one.serialize(s),
            many => many.serialize(s),
        }
    }

    pub fn deserialize<'de, T: DeserializeOwned, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Vec<T>, D::Error> {
        struct OneOrMany<T>(std::marker::PhantomData<T>);
        impl<'de, T: DeserializeOwned> Visitor<'de> for OneOrMany<T> {
            type Value = Vec<T>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a table or an array of tables")
            }
            fn visit_map<M: MapAccess<'de>>(self, map: M) -> Result<Vec<T>, M::Error> {
                T::deserialize(de::value::MapAccessDeserializer::new(map)).map(|t| vec![t])
            }
            fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Vec<T>, A::Error> {
                Vec::deserialize(de::value::SeqAccessDeserializer::new(seq))
            }
        }
        d.deserialize_any(OneOrMany(std::marker::PhantomData))
    }
}

pub use crate::camera::CameraSpec;
pub use crate::weather::{WeatherKind, WeatherSpec};

/// Built-in scenarios, by name.
const BUILTIN: &[(&str, &str)] = &[
    (
        "haul-road-short",
        include_str!("../scenarios/haul-road-short.toml"),
    ),
    (
        "haul-road-long",
        include_str!("../scenarios/haul-road-long.toml"),
    ),
    (
        "haul-road-full-suite",
        include_str!("../scenarios/haul-road-full-suite.toml"),
    ),
    (
        "haul-road-junction",
        include_str!("../scenarios/haul-road-junction.toml"),
    ),
    (
        "haul-road-t-junction",
        include_str!("../scenarios/haul-road-t-junction.toml"),
    ),
    (
        "haul-road-left-turn",
        include_str!("../scenarios/haul-road-left-turn.toml"),
    ),
    ("haul-cycle", include_str!("../scenarios/haul-cycle.toml")),
    (
        "haul-cycle-wheel-loader",
        include_str!("../scenarios/haul-cycle-wheel-loader.toml"),
    ),
    ("open-pit", include_str!("../scenarios/open-pit.toml")),
    (
        "haul-road-network",
        include_str!("../scenarios/haul-road-network.toml"),
    ),
];

/// The scenario `mineloop run` uses when none is given.
pub const DEFAULT_SCENARIO: &str = "haul-road-short";

/// A scenario that cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Neither a built-in name nor a readable file.
    #[error("scenario {0:?} is neither a built-in scenario ({list}) nor a readable file: {1}", list = builtin_names().join(", "))]
    NotFound(String, std::io::Error),
    /// The file is not valid scenario TOML (the message names the field).
    #[error("scenario {origin}: {message}")]
    Parse {
        /// File path or built-in name.
        origin: String,
        /// What is wrong, with the field and line.
        message: String,
    },
    /// A value is out of its allowed range.
    #[error("scenario {origin}: field `{field}` {message}")]
    Invalid {
        /// File path or built-in name.
        origin: String,
        /// Dotted path of the field.
        field: String,
        /// What is wrong.
        message: String,
    },
}

/// Names of the built-in scenarios.
pub fn builtin_names() -> Vec<&'static str> {
    BUILTIN.iter().map(|(n, _)| *n).collect()
}

/// A whole scenario.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name shown in results.
    pub name: String,
    /// Seed of every random choice (overridable with `--seed`).
    pub seed: u64,
    /// An imported map (DEM and regions, see `docs/MAPS.md`) instead of a
    /// generated road. With it the map gives the terrain and the road, and
    /// the file has neither a `[terrain]` nor a `[road]` table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<MapSpec>,
    /// Terrain generation.
    pub terrain: TerrainSpec,
    /// The haul road and route.
    pub road: RoadSpec,
    /// The ego truck.
    #[serde(default)]
    pub vehicle: VehicleSpec,
    /// Stepping, limits and termination.
    pub episode: EpisodeSpec,
    /// Ray-cast LiDARs on the ego truck.
    #[serde(default)]
    pub lidar: Vec<LidarSpec>,
    /// Other machines on the haul road (none when the table is absent).
    #[serde(default)]
    pub traffic: TrafficSpec,
    /// Static obstacles on the road (rocks, a broken-down truck).
    #[serde(default)]
    pub obstacle: Vec<ObstacleSpec>,
    /// Stockpiles of broken rock beside the road: they hide what is behind
    /// them from the LiDARs and cameras.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub stockpile: Vec<StockpileSpec>,
    /// Temporary work zones closing the ego's lane, marked with cones.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub work_zone: Vec<WorkZoneSpec>,
    /// Stretches of the road in another condition than `road.condition`
    /// (a wet patch behind the water cart, mud on the pit floor).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub road_patch: Vec<RoadPatchSpec>,
    /// A loading area at the route's start: the ego departs from the face,
    /// beside the excavator.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loading_area: Option<AreaSpec>,
    /// A dumping area at the route's end: the ego approaches the dump edge
    /// and stops at the dump point short of its berm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dumping_area: Option<AreaSpec>,
    /// Junctions: each a crossroads or a T-junction, a straight haul road
    /// crossing the route (or ending on it), with its own traffic
    /// (`traffic.crossing_per_km`) and a right-of-way rule. One is written
    /// `[junction]`, several `[[junction]]`, in the order along the road.
    #[serde(default, with = "one_or_many", skip_serializing_if = "Vec::is_empty")]
    pub junction: Vec<JunctionSpec>,
    /// The ego's way through the junction: straight on along the road (the
    /// default), or turning left or right onto the crossing road there.
    #[serde(default, skip_serializing_if = "RouteSpec::is_default")]
    pub route: RouteSpec,
    /// An open pit with benched walls that the road climbs out of on a
    /// spiral ramp, instead of a winding road with one ramp (`pit.rs`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pit: Option<PitSpec>,
    /// Weather: clear, dust, fog, rain or night, with an intensity.
    #[serde(default)]
    pub weather: WeatherSpec,
    /// The sun's place and how the light varies from frame to frame (the
    /// cameras' illumination).
    #[serde(default, skip_serializing_if = "LightSpec::is_default")]
    pub light: LightSpec,
    /// Pinhole cameras on the ego truck.
    #[serde(default)]
    pub camera: Vec<CameraSpec>,
    /// Occupancy ground truth (off unless enabled).
    #[serde(default)]
    pub occupancy: crate::occupancy::OccupancySpec,
}

/// `[light]`: the sun and the variation of the light, as the cameras see
/// it (the LiDARs bring their own light). Terrain in the shadow of a
/// highwall, a berm or a stockpile gets no direct sun.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LightSpec {
    /// The sun's height above the horizon (degrees, 0 to 90; default 40).
    #[serde(default = "default_sun_elevation")]
    pub sun_elevation_deg: f64,
    /// Where the sun stands, clockwise from the map's north (+y) in
    /// degrees, 0 to 360 (default 315, the north-west).
    #[serde(default = "default_sun_azimuth")]
    pub sun_azimuth_deg: f64,
    /// Illumination variation, 0 (steady, the default) to 1: each frame's
    /// exposure is off by an independent random factor (log-normal, sigma
    /// 0.5 at 1: a metering error, drawn afresh per camera and frame), and
    /// cloud shadows drift over the ground, taking up to 70 % of the direct
    /// sun where they pass.
    #[serde(default)]
    pub variation: f64,
}

fn default_sun_elevation() -> f64 {
    40.0
}

fn default_sun_azimuth() -> f64 {
    315.0
}

impl Default for LightSpec {
    fn default() -> LightSpec {
        LightSpec {
            sun_elevation_deg: default_sun_elevation(),
            sun_azimuth_deg: default_sun_azimuth(),
            variation: 0.0,
        }
    }
}

impl LightSpec {
    fn is_default(&self) -> bool {
        *self == LightSpec::default()
    }

    /// Unit vector towards the sun in the world frame (x east, y north).
    pub fn sun_direction(&self) -> [f64; 3] {
        let (e, a) = (
            self.sun_elevation_deg.to_radians(),
            self.sun_azimuth_deg.to_radians(),
        );
        [e.cos() * a.sin(), e.cos() * a.cos(), e.sin()]
    }
}

/// `[route]`: which way the ego takes at a junction of its road (a
/// generated `[junction]` or a map's `crossing_centreline`).
#[derive(Clone, Debug, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RouteSpec {
    /// `straight` (on along its road, the default), `left` or `right`
    /// (onto the crossing road's arm on that side of the road, to its end:
    /// the route's goal).
    #[serde(default)]
    pub turn: RouteTurn,
    /// The junction it turns at, by id (`junction-2`; a map's are its
    /// intersection regions' ids): the first junction along the road when
    /// not given. Straight on, it goes through them all.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub junction: Option<String>,
}

impl RouteSpec {
    fn is_default(&self) -> bool {
        *self == RouteSpec::default()
    }
}

/// Which way the ego's route takes at a junction.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum RouteTurn {
    /// On along the route's road.
    #[default]
    Straight,
    /// Onto the crossing road's arm on the route's left.
    Left,
    /// Onto its arm on the route's right.
    Right,
}

/// `[map]`: the map a scenario is driven on.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MapSpec {
    /// The map's `map.toml`, relative to the scenario file (absolute once
    /// loaded, so the scenario logged in `sim/scenario` finds it anywhere).
    pub file: String,
    /// Condition of the road surface in this scenario.
    #[serde(default)]
    pub condition: RoadCondition,
}

/// Which side of the haul road the mine drives on.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum TrafficSide {
    /// Keep right (e.g. the Americas, most of Europe).
    #[default]
    Right,
    /// Keep left (e.g. Australia, South Africa, Indonesia).
    Left,
}

impl TrafficSide {
    /// The sign of the forward lane's (the ego's) lateral offset from the
    /// road's centreline, lateral being positive to the left of travel:
    /// -1 keeping right, +1 keeping left.
    pub fn forward_lateral(self) -> f64 {
        match self {
            TrafficSide::Right => -1.0,
            TrafficSide::Left => 1.0,
        }
    }
}

/// Traffic on the haul road's two lanes, placed at random (seeded) along
/// them at episode start. Agents that reach the end of their lane re-enter
/// at its start once the entry is clear, so the flow keeps up for the
/// whole episode.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrafficSpec {
    /// Machines per km in the ego's direction, placed ahead of the ego only
    /// (at least `ego_clearance_m` ahead).
    #[serde(default)]
    pub same_direction_per_km: f64,
    /// Machines per km in the opposite lane.
    #[serde(default)]
    pub oncoming_per_km: f64,
    /// Share of light vehicles (pickups); the rest are haul trucks.
    #[serde(default = "default_light_share")]
    pub light_vehicle_share: f64,
    /// Free road kept ahead of the ego at the start (m).
    #[serde(default = "default_clearance")]
    pub ego_clearance_m: f64,
    /// Machines per km in each lane of a junction's crossing road.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub crossing_per_km: f64,
    /// Whether the site lets light vehicles overtake slower haul trucks
    /// (where the road is wide enough; see `traffic/pass.rs`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub overtaking: bool,
    /// Move machines far from the ego on every physics step too, as the
    /// near ones. By default one beyond `traffic::FINE_RADIUS_M` moves
    /// once a tick, over the whole tick (the world runs faster; the
    /// engine's step is then the tick, as SUMO's is its step length).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub far_full_rate: bool,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn default_light_share() -> f64 {
    0.2
}

fn default_clearance() -> f64 {
    80.0
}

impl Default for TrafficSpec {
    fn default() -> Self {
        Self {
            same_direction_per_km: 0.0,
            oncoming_per_km: 0.0,
            light_vehicle_share: default_light_share(),
            ego_clearance_m: default_clearance(),
            crossing_per_km: 0.0,
            overtaking: false,
            far_full_rate: false,
        }
    }
}

/// What a static obstacle is.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum ObstacleKind {
    /// A boulder fallen from a highwall or a truck.
    Boulder,
    /// A haul truck stopped on the road.
    BrokenDownTruck,
    /// A wheel loader standing on the road (it does not drive).
    WheelLoader,
    /// Rock spilled from a truck's body: a heap 6 m along the lane, 1.2 m
    /// high.
    FallenMaterial,
}

/// A static obstacle placed along the road.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// What it is.
    pub kind: ObstacleKind,
    /// Distance along the road centreline from the route start (m).
    pub s_m: f64,
    /// Offset from the centreline, positive to the left of travel (m).
    pub lateral_m: f64,
}

/// `[pit]`: an open pit, its floor at the foot of the road's ramp and its
/// rim at the head. The ramp spirals up its benched walls at
/// `road.max_grade`; the loading area (if any) lies on the floor and the
/// dumping area past the rim.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PitSpec {
    /// Floor to rim (m).
    pub depth_m: f64,
    /// Height of a bench's face (m).
    #[serde(default = "default_bench_height")]
    pub bench_height_m: f64,
    /// Width of the flat catch bench at each face's foot (m).
    #[serde(default = "default_bench_width")]
    pub bench_width_m: f64,
    /// Angle of the faces from the horizontal (degrees).
    #[serde(default = "default_face_angle")]
    pub face_angle_deg: f64,
}

fn default_bench_height() -> f64 {
    10.0
}

fn default_bench_width() -> f64 {
    8.0
}

fn default_face_angle() -> f64 {
    70.0
}

/// A stockpile: a cone of broken rock at its angle of repose (37 degrees),
/// flat-topped, standing on the ground beside the road. Trucks keep out of
/// it (a no-go region), and it hides what is behind it.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StockpileSpec {
    /// Road distance of its centre from the route start (m); with
    /// `lateral_m`, unless `corner` places it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub s_m: Option<f64>,
    /// Offset of its centre from the road's centreline, positive to the
    /// left of travel (m); its foot must clear the road's berm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lateral_m: Option<f64>,
    /// In place of `s_m` and `lateral_m`: in the `[junction]`'s corner
    /// before its box on the route's `left` or `right`, between the road
    /// and the crossing road's arm that way, as near the box as its foot
    /// stays clear of both roads' berms (the world works out where on each
    /// map), so that it hides that arm from the approach.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corner: Option<StockpileCorner>,
    /// Radius of its foot (m).
    #[serde(default = "default_stockpile_radius")]
    pub radius_m: f64,
    /// Height above the ground at its centre (m).
    #[serde(default = "default_stockpile_height")]
    pub height_m: f64,
}

/// Which corner of the junction a stockpile stands in, seen along the
/// route before the box.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum StockpileCorner {
    /// Between the road and the crossing road's arm on the route's left.
    Left,
    /// Between the road and the arm on the route's right.
    Right,
}

impl StockpileSpec {
    /// A stockpile of the default radius and height at road distance `s_m`
    /// and offset `lateral_m` (as the file's fields).
    pub fn new(s_m: f64, lateral_m: f64) -> StockpileSpec {
        StockpileSpec {
            s_m: Some(s_m),
            lateral_m: Some(lateral_m),
            corner: None,
            radius_m: default_stockpile_radius(),
            height_m: default_stockpile_height(),
        }
    }

    /// A stockpile of the default radius and height in the junction's
    /// `corner`.
    pub fn in_corner(corner: StockpileCorner) -> StockpileSpec {
        StockpileSpec {
            s_m: None,
            lateral_m: None,
            corner: Some(corner),
            radius_m: default_stockpile_radius(),
            height_m: default_stockpile_height(),
        }
    }
}

fn default_stockpile_radius() -> f64 {
    16.0
}

fn default_stockpile_height() -> f64 {
    9.0
}

/// The slope of a stockpile's flanks: broken rock's angle of repose, about
/// 37 degrees.
pub const REPOSE_SLOPE: f64 = 0.7536;

/// A temporary work zone: the ego's lane closed over a stretch of road,
/// marked by a taper of cones across the lane ahead of it, a line of cones
/// along the road's centreline beside it and a taper back out; traffic in
/// that direction passes through the oncoming lane.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct WorkZoneSpec {
    /// Distance along the road centreline from the route start to where
    /// the lane is fully closed (m); the approach taper lies before it.
    pub s_m: f64,
    /// Length of the closure (m).
    pub length_m: f64,
}

/// A stretch of the road, across its carriageway and shoulders, whose
/// surface is in another condition than the rest: the tyres' friction and
/// rolling resistance, the machines' braking and gaps, and the road's look
/// follow it there.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RoadPatchSpec {
    /// Distance along the road centreline from the route start to where
    /// the stretch begins (m).
    pub s_m: f64,
    /// Length of the stretch (m).
    pub length_m: f64,
    /// Its condition.
    pub condition: RoadCondition,
}

/// A loading or dumping area: a flat pad wider than the road at one of its
/// ends, with its own speed limit.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AreaSpec {
    /// Length of the pad along the road (m).
    #[serde(default = "default_area_length")]
    pub length_m: f64,
    /// Half of the pad's width (m).
    #[serde(default = "default_area_half_width")]
    pub half_width_m: f64,
    /// Speed limit on the pad (km/h).
    #[serde(default = "default_area_limit")]
    pub speed_limit_kmh: f64,
    /// What loads the trucks at a loading area (a dumping area takes only
    /// the default).
    #[serde(default, skip_serializing_if = "LoadingTool::is_shovel")]
    pub loader: LoadingTool,
}

/// The machine that loads the trucks at a loading area.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum LoadingTool {
    /// A face shovel standing at the face, swinging its dipper.
    #[default]
    Shovel,
    /// A wheel loader carrying each bucket from the face to the truck (with
    /// a `[dumping_area]`: it loads the cycle's trucks).
    WheelLoader,
}

impl LoadingTool {
    fn is_shovel(&self) -> bool {
        *self == LoadingTool::Shovel
    }
}

fn default_area_length() -> f64 {
    60.0
}

fn default_area_half_width() -> f64 {
    30.0
}

fn default_area_limit() -> f64 {
    15.0
}

impl Default for AreaSpec {
    fn default() -> Self {
        AreaSpec {
            length_m: default_area_length(),
            half_width_m: default_area_half_width(),
            speed_limit_kmh: default_area_limit(),
            loader: LoadingTool::Shovel,
        }
    }
}

/// Which road of a junction has the right of way.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum JunctionPriority {
    /// The route's haul road: crossing traffic gives way to it.
    #[default]
    HaulRoad,
    /// The crossing road: the ego gives way (a give-way sign on its
    /// approach).
    Crossing,
    /// Neither: the machines' own ranks decide (a light vehicle gives way
    /// to a haul truck, an empty truck to a loaded one, then the later
    /// arrival).
    None,
}

impl JunctionPriority {
    /// The road with the right of way: 0 the route's, 1 the crossing;
    /// `None` where neither has it.
    pub fn road(self) -> Option<usize> {
        match self {
            JunctionPriority::HaulRoad => Some(0),
            JunctionPriority::Crossing => Some(1),
            JunctionPriority::None => None,
        }
    }
}

/// The share of machines that turn at a junction where none is given:
/// 0.3 of the road's at a T-junction (`tee`), none at a crossroads.
pub fn default_turn_share(tee: bool) -> f64 {
    if tee { 0.3 } else { 0.0 }
}

/// Which arms of a junction's crossing road there are, seen along the
/// route.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum JunctionArms {
    /// Both: a crossroads, whose traffic drives straight through.
    #[default]
    Both,
    /// The arm on the route's left only: a T-junction.
    Left,
    /// The arm on the route's right only: a T-junction.
    Right,
}

/// `[junction]`: a crossroads or a T-junction on a generated road. A
/// straight two-lane haul road as wide as the route's crosses it on the
/// level (`arms = "both"`), with berms along both, and its traffic drives
/// straight through (or `turn_share` of it turns); or one arm of it meets
/// the route's road (`arms = "left"` or `"right"`), and its traffic turns
/// onto the road either way, while `turn_share` of the road's traffic
/// turns into it. Who gives way:
/// the road without priority to the one with it, then a turning machine
/// to one going straight on; at a junction without priority (`priority =
/// "none"`), light vehicles to haul trucks, then empty trucks to loaded
/// ones, then the later arrival. Where the site says so (`uphill_first`),
/// at any junction a machine not climbing to the box gives way to one
/// climbing to it, after the load and before the arrival.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct JunctionSpec {
    /// Road distance of the crossing from the route start (m); the road
    /// must be level there (off the ramp).
    pub s_m: f64,
    /// Angle between the roads (degrees, 60 to 120).
    #[serde(default = "default_junction_angle")]
    pub angle_deg: f64,
    /// Length of each arm of the crossing road (m); an arm stops short of
    /// the terrain's edge or of the route's road where it would meet it
    /// again.
    #[serde(default = "default_junction_arm")]
    pub arm_m: f64,
    /// The road with the right of way.
    #[serde(default)]
    pub priority: JunctionPriority,
    /// Speed limit in the junction box (km/h).
    #[serde(default = "default_junction_limit")]
    pub speed_limit_kmh: f64,
    /// Which arms the crossing road has: `both` (a crossroads), `left` or
    /// `right` (a T-junction).
    #[serde(default)]
    pub arms: JunctionArms,
    /// The share of the machines arriving on a lane that goes on through
    /// the box that turn instead (0 to 1): at a T-junction the route
    /// road's machines turning into the arm (0.3 when not given; the arm's
    /// own machines all turn, half each way); at a crossroads those of
    /// every lane turning onto the other road, half each way (none when not
    /// given: its traffic goes straight on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turn_share: Option<f64>,
    /// The site's rule that a machine climbing to the box (its lane rising
    /// 2 % or more over the 50 m before it) has the right of way over one
    /// that is not (coming down, or on the level), after the road's
    /// priority, turning, weight and load. A generated junction is level, so this tells only where a
    /// map's junction lies on a grade, or in a file made for one.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub uphill_first: bool,
}

impl JunctionSpec {
    /// A right-angled crossroads at road distance `s_m` with the defaults.
    pub fn new(s_m: f64) -> JunctionSpec {
        JunctionSpec {
            s_m,
            angle_deg: default_junction_angle(),
            arm_m: default_junction_arm(),
            priority: JunctionPriority::default(),
            speed_limit_kmh: default_junction_limit(),
            arms: JunctionArms::default(),
            turn_share: None,
            uphill_first: false,
        }
    }

    /// The share of machines that turn (see `turn_share`), defaults
    /// resolved.
    pub fn turn_share(&self) -> f64 {
        self.turn_share
            .unwrap_or(default_turn_share(self.arms != JunctionArms::Both))
    }
}

fn default_junction_angle() -> f64 {
    90.0
}

fn default_junction_arm() -> f64 {
    450.0
}

fn default_junction_limit() -> f64 {
    30.0
}

/// Procedural terrain around the road.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TerrainSpec {
    /// Side of the square terrain (m).
    pub size_m: f64,
    /// Grid spacing (m).
    pub resolution_m: f64,
    /// Amplitude of the natural relief (m).
    pub relief_m: f64,
}

/// The generated haul road the route follows.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RoadSpec {
    /// Route length (m).
    pub length_m: f64,
    /// Half of the drivable width (m) on straights; curves widen to four
    /// haul-truck widths where this is narrower.
    pub half_width_m: f64,
    /// Steepest grade of the ramp (rise over run).
    pub max_grade: f64,
    /// Height of the berms (windrows) along both edges (m).
    pub berm_height_m: f64,
    /// Speed limit (km/h).
    pub speed_limit_kmh: f64,
    /// Which side the mine drives on; the ego's route runs in the lane of
    /// that side.
    #[serde(default)]
    pub traffic_side: TrafficSide,
    /// Condition of the running surface: sets tyre friction and rolling
    /// resistance on the road and off it, and the look of the road.
    #[serde(default)]
    pub condition: RoadCondition,
    /// Whether the route climbs the ramp or goes down it.
    #[serde(default)]
    pub ramp: RampDirection,
    /// Speed limit on the ramp, where the grade exceeds 3 % (km/h); the
    /// road's limit when absent. Mines post lower limits on ramps, for
    /// descending loaded trucks above all.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ramp_speed_limit_kmh: Option<f64>,
}

/// Which way the route takes the ramp.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum RampDirection {
    /// Uphill: out of the pit, the loaded haul.
    #[default]
    Ascent,
    /// Downhill: into the pit.
    Descent,
}

/// Condition of the haul road's surface (and of the ground around it).
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum RoadCondition {
    /// Dry, compacted and maintained.
    #[default]
    Dry,
    /// Wet: after rain or the water cart.
    Wet,
    /// Muddy: wet fines on the surface.
    Muddy,
    /// Loose gravel over the running surface.
    LooseGravel,
}

impl RoadCondition {
    /// The slipperiest of `conditions` (the lowest friction on the road).
    pub fn slipperiest(conditions: impl IntoIterator<Item = RoadCondition>) -> RoadCondition {
        conditions
            .into_iter()
            .min_by(|a, b| {
                let mu = |c: &RoadCondition| c.grip(crate::world::Surface::Road).0;
                mu(a).total_cmp(&mu(b))
            })
            .unwrap_or_default()
    }

    /// Its friction on the road as a share of the dry road's.
    pub fn grip_ratio(self) -> f64 {
        let mu = |c: RoadCondition| f64::from(c.grip(crate::world::Surface::Road).0);
        mu(self) / mu(RoadCondition::Dry)
    }
}

impl Scenario {
    /// The slipperiest condition of its road: `road.condition` or a
    /// `[[road_patch]]`'s.
    pub fn slipperiest_condition(&self) -> RoadCondition {
        RoadCondition::slipperiest(
            std::iter::once(self.road.condition).chain(self.road_patch.iter().map(|z| z.condition)),
        )
    }
}

impl RoadSpec {
    /// Lateral offset of the ego's lane centre from the road's centreline
    /// (m, positive left): a quarter of the carriageway to the traffic side.
    pub fn ego_lane_lateral(&self) -> f64 {
        match self.traffic_side {
            TrafficSide::Right => -self.half_width_m / 2.0,
            TrafficSide::Left => self.half_width_m / 2.0,
        }
    }
}

impl RoadCondition {
    /// Tyre-ground friction coefficient and rolling resistance on a
    /// surface in this condition. Values are typical figures for haul
    /// roads (dry compacted gravel about 0.65 and 2 %, wet 0.45, mud 0.3;
    /// loose material raises the rolling resistance), rounded; off-road
    /// ground and berms are rougher and looser than the road.
    pub fn grip(self, surface: crate::world::Surface) -> (f32, f32) {
        use crate::world::Surface;
        let (mu, rr) = match self {
            RoadCondition::Dry => (0.65, 0.02),
            RoadCondition::Wet => (0.45, 0.03),
            RoadCondition::Muddy => (0.30, 0.08),
            RoadCondition::LooseGravel => (0.50, 0.04),
        };
        match surface {
            Surface::Road => (mu, rr),
            Surface::Berm => (mu * 0.8, rr + 0.06),
            Surface::Rock => (mu * 0.9, rr + 0.03),
        }
    }
}

/// The ego haul truck.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// Payload in the dump body (kg); 0 for an empty truck.
    #[serde(default)]
    pub payload_kg: f64,
}

/// How the episode runs.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EpisodeSpec {
    /// Control period, one tick (s).
    pub dt_s: f64,
    /// Physics steps per tick.
    pub physics_substeps: u32,
    /// Simulated time after which the episode ends with a timeout (s).
    pub time_limit_s: f64,
    /// Continuous off-road time that ends the episode (s).
    pub off_road_limit_s: f64,
    /// Lockstep: how long tick k waits for its control (ms).
    pub control_timeout_ms: u64,
    /// Consecutive control timeouts that end the episode.
    pub max_consecutive_timeouts: u32,
}

/// A ray-cast spinning LiDAR (Ouster OS2-128 geometry by default).
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LidarSpec {
    /// Sensor id (frame and key name).
    pub id: String,
    /// Mount position in the ego frame (m).
    pub mount_xyz: [f64; 3],
    /// Mount roll, pitch, yaw in the ego frame (degrees).
    pub mount_rpy_deg: [f64; 3],
    /// Number of beams (rings), spread uniformly over the vertical field
    /// unless `beam_altitudes_deg` places them.
    pub beams: u32,
    /// Columns per sweep (azimuth steps).
    pub columns: u32,
    /// Vertical field of view, symmetric about the horizon (degrees).
    pub vertical_fov_deg: f64,
    /// Closest range reported (m).
    pub range_min_m: f64,
    /// Farthest range reported (m).
    pub range_max_m: f64,
    /// Each beam's elevation above the sensor's horizontal plane (degrees),
    /// ring 0 first, for a sensor whose beams are not evenly spread: one a
    /// beam, strictly descending or ascending. An Ouster's
    /// `beam_altitude_angles` (from its metadata JSON, top beam first) can be
    /// pasted as they are; `vertical_fov_deg` is then not used. Empty (the
    /// default): `beams` spread uniformly over `vertical_fov_deg`, top beam
    /// first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub beam_altitudes_deg: Vec<f64>,
}

impl Scenario {
    /// Loads a built-in scenario by name, or else a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        if let Some((name, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
            return Scenario::parse(text, name);
        }
        let path = PathBuf::from(name_or_path);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| ScenarioError::NotFound(name_or_path.to_string(), e))?;
        Scenario::parse(&text, &path.display().to_string())
    }

    /// Loads a scenario file.
    pub fn from_file(path: &Path) -> Result<Scenario, ScenarioError> {
        Scenario::load(&path.display().to_string())
    }

    /// The scenario as TOML that `Scenario::parse` reads back unchanged.
    /// A scenario on a map writes its `[map]` table (the road's condition
    /// in it) and no `[terrain]` or `[road]`, which the map gives.
    pub fn to_toml(&self) -> String {
        // Every field is a plain number, string, array or table: serializing
        // cannot fail for this type.
        let Some(map) = &self.map else {
            return toml::to_string(self).unwrap_or_default();
        };
        let mut s = self.clone();
        s.map = Some(MapSpec {
            condition: self.road.condition,
            ..map.clone()
        });
        let Ok(mut table) = toml::Table::try_from(&s) else {
            return String::new();
        };
        table.remove("terrain");
        table.remove("road");
        toml::to_string(&table).unwrap_or_default()
    }

    /// Parses scenario TOML; `origin` names it in errors (and, for a
    /// scenario on a map, is the file its `map.file` is relative to).
    pub fn parse(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let parse_err = |e: &dyn std::fmt::Display| ScenarioError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        };
        let mut table: toml::Table = toml::from_str(text).map_err(|e| parse_err(&e))?;
        let s: Scenario = if table.contains_key("map") {
            fill_from_map(&mut table, origin)?;
            table.try_into().map_err(|e| parse_err(&e))?
        } else {
            toml::from_str(text).map_err(|e| parse_err(&e))?
        };
        s.validate(origin)?;
        Ok(s)
    }

    fn validate(&self, origin: &str) -> Result<(), ScenarioError> {
        let bad = |field: &str, message: &str| ScenarioError::Invalid {
            origin: origin.to_string(),
            field: field.to_string(),
            message: message.to_string(),
        };
        self.occupancy
            .validate()
            .map_err(|(field, message)| bad(field, &message))?;
        let positive = [
            ("terrain.size_m", self.terrain.size_m),
            ("terrain.resolution_m", self.terrain.resolution_m),
            ("road.length_m", self.road.length_m),
            ("road.half_width_m", self.road.half_width_m),
            ("road.speed_limit_kmh", self.road.speed_limit_kmh),
            (
                "road.ramp_speed_limit_kmh",
                self.road.ramp_speed_limit_kmh.unwrap_or(1.0),
            ),
            ("episode.dt_s", self.episode.dt_s),
            ("episode.time_limit_s", self.episode.time_limit_s),
            ("episode.off_road_limit_s", self.episode.off_road_limit_s),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, "must be a positive number"));
            }
        }
        let cells = self.terrain.size_m / self.terrain.resolution_m;
        // The generator's own limits; a map's terrain and road are as
        // surveyed (and were checked when the map was read).
        let generated = self.map.is_none();
        if generated && !(2.0..=4096.0).contains(&cells) {
            return Err(bad(
                "terrain.resolution_m",
                "must give between 2 and 4096 cells across terrain.size_m",
            ));
        }
        if generated && self.road.length_m + 100.0 > self.terrain.size_m * 1.6 {
            return Err(bad(
                "road.length_m",
                "is too long for the terrain; raise terrain.size_m",
            ));
        }
        if generated && !(0.0..=0.2).contains(&self.road.max_grade) {
            return Err(bad("road.max_grade", "must be between 0 and 0.2"));
        }
        if !(0.0..=10.0).contains(&self.road.berm_height_m) {
            return Err(bad("road.berm_height_m", "must be between 0 and 10 m"));
        }
        if !(0.0..=400_000.0).contains(&self.vehicle.payload_kg) {
            return Err(bad("vehicle.payload_kg", "must be between 0 and 400000 kg"));
        }
        if !(1..=100).contains(&self.episode.physics_substeps) {
            return Err(bad("episode.physics_substeps", "must be between 1 and 100"));
        }
        if self.episode.control_timeout_ms == 0 {
            return Err(bad("episode.control_timeout_ms", "must be at least 1"));
        }
        for (i, l) in self.lidar.iter().enumerate() {
            let f = |name: &str| format!("lidar[{i}].{name}");
            if mineloop_protocol::Keys::new(&l.id).is_err() {
                return Err(bad(&f("id"), "must be 1-64 characters of [A-Za-z0-9_-]"));
            }
            if !(1..=512).contains(&l.beams) {
                return Err(bad(&f("beams"), "must be between 1 and 512"));
            }
            if !(1..=4096).contains(&l.columns) {
                return Err(bad(&f("columns"), "must be between 1 and 4096"));
            }
            if !(l.range_min_m >= 0.0 && l.range_max_m > l.range_min_m) {
                return Err(bad(&f("range_max_m"), "must exceed range_min_m >= 0"));
            }
            if !(0.0..180.0).contains(&l.vertical_fov_deg) {
                return Err(bad(&f("vertical_fov_deg"), "must be in [0, 180)"));
            }
            if self.lidar[..i].iter().any(|o| o.id == l.id) {
                return Err(bad(&f("id"), "repeats an earlier lidar id"));
            }
            let table = &l.beam_altitudes_deg;
            if !table.is_empty() {
                let name = f("beam_altitudes_deg");
                if table.len() != l.beams as usize {
                    return Err(bad(
                        &name,
                        &format!("has {} angles for {} beams", table.len(), l.beams),
                    ));
                }
                if let Some(k) = table.iter().position(|a| a.is_nan() || a.abs() >= 90.0) {
                    return Err(bad(
                        &name,
                        &format!("angle {k} ({}) must be between -90 and 90", table[k]),
                    ));
                }
                let down = table.windows(2).all(|p| p[1] < p[0]);
                let up = table.windows(2).all(|p| p[1] > p[0]);
                if !(down || up) {
                    return Err(bad(
                        &name,
                        "must be strictly descending or ascending (the beams in ring order)",
                    ));
                }
            }
        }
        for (i, c) in self.camera.iter().enumerate() {
            let f = |name: &str| format!("camera[{i}].{name}");
            if mineloop_protocol::Keys::new(&c.id).is_err() {
                return Err(bad(&f("id"), "must be 1-64 characters of [A-Za-z0-9_-]"));
            }
            if self.camera[..i].iter().any(|o| o.id == c.id) {
                return Err(bad(&f("id"), "repeats an earlier camera id"));
            }
            if !(16..=4096).contains(&c.width) || !(16..=4096).contains(&c.height) {
                return Err(bad(
                    &f("width"),
                    "width and height must be 16 to 4096 pixels",
                ));
            }
            if !(10.0..=170.0).contains(&c.hfov_deg) {
                return Err(bad(&f("hfov_deg"), "must be between 10 and 170 degrees"));
            }
            let per_tick = 1.0 / (c.rate_hz * self.episode.dt_s);
            if !(c.rate_hz > 0.0 && per_tick >= 1.0 && (per_tick - per_tick.round()).abs() < 1e-6) {
                return Err(bad(
                    &f("rate_hz"),
                    "must divide the tick rate (1 / episode.dt_s) into whole ticks",
                ));
            }
            if c.format != "jpeg" && c.format != "rgb8" {
                return Err(bad(&f("format"), "must be \"jpeg\" or \"rgb8\""));
            }
            if c.distortion.iter().any(|&v| v != 0.0)
                && let Err(e) = crate::camera::Camera::new(c.clone())
            {
                return Err(bad(&f("distortion"), &e));
            }
        }
        if !(0.0..=1.0).contains(&self.weather.intensity) {
            return Err(bad("weather.intensity", "must be between 0 and 1"));
        }
        let l = &self.light;
        if !(0.0..=90.0).contains(&l.sun_elevation_deg) {
            return Err(bad(
                "light.sun_elevation_deg",
                "must be between 0 and 90 degrees",
            ));
        }
        if !(0.0..360.0).contains(&l.sun_azimuth_deg) {
            return Err(bad(
                "light.sun_azimuth_deg",
                "must be at least 0 and under 360 degrees",
            ));
        }
        if !(0.0..=1.0).contains(&l.variation) {
            return Err(bad("light.variation", "must be between 0 and 1"));
        }
        let t = &self.traffic;
        for (field, v) in [
            ("traffic.same_direction_per_km", t.same_direction_per_km),
            ("traffic.oncoming_per_km", t.oncoming_per_km),
        ] {
            if !(0.0..=40.0).contains(&v) {
                return Err(bad(field, "must be between 0 and 40 machines per km"));
            }
        }
        if !(0.0..=1.0).contains(&t.light_vehicle_share) {
            return Err(bad(
                "traffic.light_vehicle_share",
                "must be between 0 and 1",
            ));
        }
        if !(t.ego_clearance_m.is_finite() && t.ego_clearance_m >= 0.0) {
            return Err(bad(
                "traffic.ego_clearance_m",
                "must be a non-negative number",
            ));
        }
        for (name, area) in [
            ("loading_area", &self.loading_area),
            ("dumping_area", &self.dumping_area),
        ] {
            let Some(a) = area else { continue };
            // On a map the road is the map's: the bays are checked to fit
            // its pads where the world is built.
            let on_map = self.map.is_some();
            if on_map && (self.loading_area.is_none() || self.dumping_area.is_none()) {
                return Err(bad(
                    name,
                    "on a map comes with the other area: [loading_area] and [dumping_area] \
                     together run the load-haul-dump cycle on the map's pads at the \
                     centreline's ends (a pad alone is the map's loading or dumping region)",
                ));
            }
            let f = |field: &str| format!("{name}.{field}");
            if !(a.length_m.is_finite() && (20.0..=150.0).contains(&a.length_m))
                || (!on_map && a.length_m > self.road.length_m / 3.0)
            {
                return Err(bad(
                    &f("length_m"),
                    if on_map {
                        "must be between 20 and 150 m"
                    } else {
                        "must be between 20 and 150 m and at most a third of road.length_m"
                    },
                ));
            }
            if !(a.half_width_m.is_finite()
                && (on_map || a.half_width_m >= self.road.half_width_m)
                && a.half_width_m <= 60.0)
            {
                return Err(bad(
                    &f("half_width_m"),
                    if on_map {
                        "must be at most 60 m"
                    } else {
                        "must be between road.half_width_m and 60 m"
                    },
                ));
            }
            if !(a.speed_limit_kmh.is_finite() && a.speed_limit_kmh > 0.0) {
                return Err(bad(&f("speed_limit_kmh"), "must be a positive number"));
            }
            if a.loader != LoadingTool::Shovel {
                if name == "dumping_area" {
                    return Err(bad(&f("loader"), "only a loading_area has a loader"));
                }
                if self.dumping_area.is_none() {
                    return Err(bad(
                        &f("loader"),
                        "a wheel loader loads the trucks of the load-haul-dump cycle: add a \
                         [dumping_area] at the road's end (or keep the shovel)",
                    ));
                }
            }
        }
        if !(0.0..=40.0).contains(&t.crossing_per_km) {
            return Err(bad(
                "traffic.crossing_per_km",
                "must be between 0 and 40 machines per km",
            ));
        }
        let many = self.junction.len() > 1;
        for (k, j) in self.junction.iter().enumerate() {
            // `junction.s_m`, or `junction[1].s_m` where there are several.
            let f = |name: &str| {
                if many {
                    format!("junction[{k}].{name}")
                } else {
                    format!("junction.{name}")
                }
            };
            if self.map.is_some() {
                return Err(bad(
                    "junction",
                    "is for generated roads; a map gives its junction as a crossing_centreline feature (docs/MAPS.md)",
                ));
            }
            let room = 80.0..=(self.road.length_m - 80.0);
            if !(j.s_m.is_finite() && room.contains(&j.s_m)) {
                return Err(bad(
                    &f("s_m"),
                    &format!(
                        "must be 80 m from the road's ends ({:.0} to {:.0} m)",
                        room.start(),
                        room.end()
                    ),
                ));
            }
            if let Some(before) = k.checked_sub(1).map(|b| &self.junction[b])
                && j.s_m - before.s_m < crate::junction::JUNCTION_SPACING_M
            {
                return Err(bad(
                    &f("s_m"),
                    &format!(
                        "lies {:.0} m past junction[{}] (s_m = {}); junctions are listed along the road, {} m or more apart",
                        j.s_m - before.s_m,
                        k - 1,
                        before.s_m,
                        crate::junction::JUNCTION_SPACING_M
                    ),
                ));
            }
            if !(j.angle_deg.is_finite() && (60.0..=120.0).contains(&j.angle_deg)) {
                return Err(bad(&f("angle_deg"), "must be between 60 and 120 degrees"));
            }
            if !(j.arm_m.is_finite() && (100.0..=1000.0).contains(&j.arm_m)) {
                return Err(bad(&f("arm_m"), "must be between 100 and 1000 m"));
            }
            if !(j.speed_limit_kmh.is_finite() && j.speed_limit_kmh > 0.0) {
                return Err(bad(&f("speed_limit_kmh"), "must be a positive number"));
            }
            if j.turn_share
                .is_some_and(|t| !(t.is_finite() && (0.0..=1.0).contains(&t)))
            {
                return Err(bad(&f("turn_share"), "must be between 0 and 1"));
            }
            if self.loading_area.is_some() && self.dumping_area.is_some() {
                let turning = j.turn_share.is_some_and(|t| t > 0.0);
                if j.arms != JunctionArms::Both || turning {
                    return Err(bad(
                        &if j.arms != JunctionArms::Both {
                            f("arms")
                        } else {
                            f("turn_share")
                        },
                        "a junction's turning traffic does not take part in the load-haul-dump \
                         cycle yet: with both a loading_area and a dumping_area, use a crossroads \
                         (arms = \"both\") whose traffic goes straight on (no turn_share)",
                    ));
                }
            }
        }
        if self.junction.is_empty() && self.map.is_none() && self.route.turn != RouteTurn::Straight
        {
            return Err(bad(
                "route.turn",
                "needs a [junction] to turn at (the road has no crossing road)",
            ));
        }
        if let Some(id) = &self.route.junction {
            if self.route.turn == RouteTurn::Straight {
                return Err(bad(
                    "route.junction",
                    "names the junction the route turns at: give route.turn too",
                ));
            }
            let n = self.junction.len();
            if self.map.is_none() && !(1..=n).any(|k| *id == format!("junction-{k}")) {
                return Err(bad(
                    "route.junction",
                    &format!(
                        "{id:?} is not one of the road's junctions (junction-1 to junction-{n}, along the road)"
                    ),
                ));
            }
        }
        if self.route.turn != RouteTurn::Straight && self.dumping_area.is_some() {
            return Err(bad(
                "route.turn",
                "a route that turns at the junction ends on the crossing road's arm, not at the \
                 dumping area at the road's end: drop the dumping_area or go straight on",
            ));
        }
        if self.junction.is_empty() && t.crossing_per_km > 0.0 && self.map.is_none() {
            return Err(bad(
                "traffic.crossing_per_km",
                "needs a [junction] (there is no crossing road)",
            ));
        }
        for (i, z) in self.work_zone.iter().enumerate() {
            let f = |name: &str| format!("work_zone[{i}].{name}");
            if !(z.length_m.is_finite() && (10.0..=400.0).contains(&z.length_m)) {
                return Err(bad(&f("length_m"), "must be between 10 and 400 m"));
            }
            let taper = crate::world::WORK_ZONE_TAPER_M;
            let room = (taper + 20.0)..=(self.road.length_m - z.length_m - taper - 20.0);
            if !(z.s_m.is_finite() && room.contains(&z.s_m)) {
                return Err(bad(
                    &f("s_m"),
                    &format!(
                        "must leave the zone and its tapers on the road, 20 m from its ends ({:.0} to {:.0} m)",
                        room.start(),
                        room.end()
                    ),
                ));
            }
        }
        for (i, z) in self.road_patch.iter().enumerate() {
            let f = |name: &str| format!("road_patch[{i}].{name}");
            if !(z.length_m.is_finite() && (5.0..=self.road.length_m).contains(&z.length_m)) {
                return Err(bad(
                    &f("length_m"),
                    &format!(
                        "must be between 5 m and the road's {:.0} m",
                        self.road.length_m
                    ),
                ));
            }
            let room = 0.0..=(self.road.length_m - z.length_m);
            if !(z.s_m.is_finite() && room.contains(&z.s_m)) {
                return Err(bad(
                    &f("s_m"),
                    &format!(
                        "must keep the stretch on the road ({:.0} to {:.0} m)",
                        room.start(),
                        room.end()
                    ),
                ));
            }
        }
        if let Some(p) = &self.pit {
            if self.map.is_some() {
                return Err(bad("pit", "is for generated terrain; a map brings its own"));
            }
            if !self.junction.is_empty() {
                return Err(bad("junction", "cannot cross a pit's spiral ramp"));
            }
            let checks = [
                ("pit.depth_m", p.depth_m, 20.0, 300.0),
                ("pit.bench_height_m", p.bench_height_m, 5.0, 30.0),
                ("pit.bench_width_m", p.bench_width_m, 3.0, 40.0),
                ("pit.face_angle_deg", p.face_angle_deg, 40.0, 85.0),
                ("road.max_grade", self.road.max_grade, 0.04, 0.15),
            ];
            for (field, v, lo, hi) in checks {
                if !(v.is_finite() && (lo..=hi).contains(&v)) {
                    return Err(bad(
                        field,
                        &format!("must be between {lo} and {hi} in a pit"),
                    ));
                }
            }
        }
        for (i, p) in self.stockpile.iter().enumerate() {
            let f = |name: &str| format!("stockpile[{i}].{name}");
            if self.map.is_some() {
                return Err(bad(
                    "stockpile",
                    "is for generated roads; shape stockpiles into the map's DEM",
                ));
            }
            match (p.s_m, p.lateral_m, p.corner) {
                (Some(_), Some(_), None) => {}
                (None, None, Some(corner)) => {
                    let side = match corner {
                        StockpileCorner::Left => JunctionArms::Left,
                        StockpileCorner::Right => JunctionArms::Right,
                    };
                    // In the first junction's corner.
                    match self.junction.first() {
                        None => return Err(bad(&f("corner"), "needs a [junction]")),
                        Some(j) if j.arms != JunctionArms::Both && j.arms != side => {
                            return Err(bad(
                                &f("corner"),
                                &format!(
                                    "the junction has no arm on that side (junction.arms = \"{}\")",
                                    if j.arms == JunctionArms::Left {
                                        "left"
                                    } else {
                                        "right"
                                    }
                                ),
                            ));
                        }
                        Some(_) => {}
                    }
                }
                (_, _, Some(_)) => {
                    return Err(bad(
                        &f("corner"),
                        "places the stockpile itself: give corner or s_m and lateral_m, not both",
                    ));
                }
                (None, _, None) => {
                    return Err(bad(&f("s_m"), "is missing (or give corner)"));
                }
                (_, None, None) => {
                    return Err(bad(&f("lateral_m"), "is missing (or give corner)"));
                }
            }
            if let Some(s_m) = p.s_m
                && !(s_m.is_finite() && (0.0..=self.road.length_m).contains(&s_m))
            {
                return Err(bad(
                    &f("s_m"),
                    "must lie along the road (0 to road.length_m)",
                ));
            }
            if !(p.radius_m.is_finite() && (4.0..=60.0).contains(&p.radius_m)) {
                return Err(bad(&f("radius_m"), "must be between 4 and 60 m"));
            }
            let tallest = 0.95 * p.radius_m * REPOSE_SLOPE;
            if !(p.height_m.is_finite() && p.height_m >= 1.0 && p.height_m <= tallest) {
                return Err(bad(
                    &f("height_m"),
                    &format!(
                        "must be between 1 m and {tallest:.1} m (a {:.0} m foot at the angle of repose)",
                        p.radius_m
                    ),
                ));
            }
            let clear = crate::world::road_reach(self.road.half_width_m) + p.radius_m;
            if let Some(lateral_m) = p.lateral_m
                && !(lateral_m.is_finite() && lateral_m.abs() >= clear)
            {
                return Err(bad(
                    &f("lateral_m"),
                    &format!(
                        "must put its foot clear of the road and its berm (|lateral_m| >= {clear:.1} m)"
                    ),
                ));
            }
        }
        for (i, o) in self.obstacle.iter().enumerate() {
            if !(o.s_m.is_finite() && (0.0..=self.road.length_m).contains(&o.s_m)) {
                return Err(bad(
                    &format!("obstacle[{i}].s_m"),
                    "must lie on the road (0 to road.length_m)",
                ));
            }
            if !(o.lateral_m.is_finite() && o.lateral_m.abs() <= self.road.half_width_m) {
                return Err(bad(
                    &format!("obstacle[{i}].lateral_m"),
                    "must lie on the carriageway (|lateral_m| <= road.half_width_m)",
                ));
            }
        }
        Ok(())
    }
}

/// Replaces a `[map]` scenario's map reference by the map's absolute path
/// and adds the `[terrain]` and `[road]` tables the map stands for.
fn fill_from_map(table: &mut toml::Table, origin: &str) -> Result<(), ScenarioError> {
    let bad = |field: &str, message: String| ScenarioError::Invalid {
        origin: origin.to_string(),
        field: field.to_string(),
        message,
    };
    for key in ["terrain", "road"] {
        if table.contains_key(key) {
            return Err(bad(
                key,
                "comes from the map (map.file): remove this table".to_string(),
            ));
        }
    }
    let Some(toml::Value::Table(map)) = table.get_mut("map") else {
        return Err(bad("map", "must be a table".to_string()));
    };
    let Some(file) = map.get("file").and_then(toml::Value::as_str) else {
        return Err(bad("map.file", "must name the map's map.toml".to_string()));
    };
    let base = Path::new(origin).parent().unwrap_or(Path::new("."));
    let path = base.join(file);
    let path = std::fs::canonicalize(&path).unwrap_or(path);
    // The outline only: the heights are decoded when the world is built.
    let m = crate::mapfile::outline(&path).map_err(|e| bad("map.file", e.to_string()))?;
    map.insert("file".into(), path.display().to_string().into());
    let condition = map
        .get("condition")
        .cloned()
        .unwrap_or_else(|| "dry".into());
    let c = &m.centreline;
    let grade = c
        .points
        .windows(2)
        .filter_map(|w| {
            let run = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
            (run > 0.0 && w[0][2].is_finite() && w[1][2].is_finite())
                .then(|| (w[1][2] - w[0][2]).abs() / run)
        })
        .fold(0.0, f64::max);
    let mut terrain = toml::Table::new();
    terrain.insert("size_m".into(), m.terrain_size_m().into());
    terrain.insert("resolution_m".into(), m.placement.resolution_m.into());
    terrain.insert("relief_m".into(), 0.0.into());
    let mut road = toml::Table::new();
    road.insert("length_m".into(), c.length().into());
    road.insert("half_width_m".into(), c.half_width_m.into());
    road.insert("max_grade".into(), grade.into());
    road.insert("berm_height_m".into(), m.manifest.berm_height_m.into());
    road.insert("speed_limit_kmh".into(), c.speed_limit_kmh.into());
    let side = match m.manifest.traffic_side {
        TrafficSide::Right => "right",
        TrafficSide::Left => "left",
    };
    road.insert("traffic_side".into(), side.into());
    road.insert("condition".into(), condition);
    table.insert("terrain".into(), terrain.into());
    table.insert("road".into(), road.into());
    Ok(())
}

/// One axis value of a stress-test sweep: an obstacle placed in the ego's
/// lane at 60 % of the road, or none.
pub type ObstaclePick = Option<ObstacleKind>;

/// Stress-test variants of `base`: every combination of `weathers`,
/// traffic `densities` (machines per km in each lane) and `obstacles`, each
/// named after what it changes (`<base>-<weather>-d<density>-<obstacle>`)
/// and checked like a scenario file. An empty axis keeps the base's value.
pub fn variants(
    base: &Scenario,
    weathers: &[WeatherSpec],
    densities: &[f64],
    obstacles: &[ObstaclePick],
) -> Result<Vec<Scenario>, ScenarioError> {
    let keep_w = [base.weather];
    let keep_d = [base.traffic.oncoming_per_km];
    let keep_o: [ObstaclePick; 1] = [None];
    let ws = if weathers.is_empty() {
        &keep_w[..]
    } else {
        weathers
    };
    let ds = if densities.is_empty() {
        &keep_d[..]
    } else {
        densities
    };
    let os = if obstacles.is_empty() {
        &keep_o[..]
    } else {
        obstacles
    };
    let lane = base.road.ego_lane_lateral();
    let mut out = Vec::new();
    for w in ws {
        for &d in ds {
            for o in os {
                let mut v = base.clone();
                v.weather = *w;
                if !densities.is_empty() {
                    v.traffic.oncoming_per_km = d;
                    v.traffic.same_direction_per_km = d;
                }
                let obstacle = match o {
                    Some(kind) => {
                        v.obstacle.push(ObstacleSpec {
                            kind: *kind,
                            s_m: 0.6 * base.road.length_m,
                            lateral_m: lane,
                        });
                        match kind {
                            ObstacleKind::Boulder => "boulder",
                            ObstacleKind::BrokenDownTruck => "broken-down-truck",
                            ObstacleKind::WheelLoader => "wheel-loader",
                            ObstacleKind::FallenMaterial => "fallen-material",
                        }
                    }
                    None => "none",
                };
                let weather = match w.kind {
                    WeatherKind::Clear => "clear".to_string(),
                    k => {
                        let kind = format!("{k:?}").to_lowercase();
                        format!("{kind}{:.0}", w.intensity * 100.0)
                    }
                };
                v.name = format!("{}-{weather}-d{d}-{obstacle}", base.name);
                v.validate(&v.name)?;
                out.push(v);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_cover_every_combination_and_read_back() {
        let base = Scenario::load("haul-road-short").expect("builtin");
        let weathers = [
            WeatherSpec::default(),
            WeatherSpec {
                kind: WeatherKind::Dust,
                intensity: 0.6,
            },
            WeatherSpec {
                kind: WeatherKind::Night,
                intensity: 1.0,
            },
        ];
        let v = variants(
            &base,
            &weathers,
            &[0.0, 8.0],
            &[None, Some(ObstacleKind::BrokenDownTruck)],
        )
        .expect("valid");
        assert_eq!(v.len(), 12);
        let names: std::collections::BTreeSet<&str> = v.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names.len(), 12, "{names:?}");
        assert!(
            names.contains("haul-road-short-dust60-d8-broken-down-truck"),
            "{names:?}"
        );
        for s in &v {
            assert_eq!(
                Scenario::parse(&s.to_toml(), "variant").expect("reads back"),
                *s
            );
        }
        let with = v
            .iter()
            .find(|s| s.name.ends_with("-d8-broken-down-truck"))
            .expect("one");
        assert_eq!(with.traffic.oncoming_per_km, 8.0);
        assert_eq!(with.obstacle.len(), 1);
        assert_eq!(
            with.obstacle[0].lateral_m, -7.0,
            "in the ego's (right) lane"
        );
        // A density past the limit is refused, naming the field.
        let err = variants(&base, &[], &[100.0], &[]).expect_err("too dense");
        assert!(
            err.to_string().contains("_per_km") && err.to_string().contains("d100"),
            "{err}"
        );
    }

    #[test]
    fn builtins_parse() {
        for name in builtin_names() {
            let s = Scenario::load(name).expect(name);
            assert_eq!(s.name, name);
        }
    }

    #[test]
    fn unknown_field_is_named() {
        let text = include_str!("../scenarios/haul-road-short.toml")
            .replace("relief_m = 10.0", "relief_m = 10.0\nbumpiness = 3");
        let err = Scenario::parse(&text, "x.toml").expect_err("unknown field");
        let msg = err.to_string();
        assert!(msg.contains("x.toml") && msg.contains("bumpiness"), "{msg}");
    }

    #[test]
    fn out_of_range_value_names_the_field() {
        let text = include_str!("../scenarios/haul-road-short.toml")
            .replace("max_grade = 0.06", "max_grade = 0.9");
        let err = Scenario::parse(&text, "x.toml").expect_err("bad grade");
        assert!(err.to_string().contains("road.max_grade"), "{err}");
    }

    #[test]
    fn light_errors_name_the_field_and_a_set_light_round_trips() {
        let base = Scenario::load("haul-road-short")
            .expect("builtin")
            .to_toml();
        assert!(
            !base.contains("[light]"),
            "the default light is not written"
        );
        for (light, field) in [
            ("sun_elevation_deg = 95.0", "light.sun_elevation_deg"),
            ("sun_elevation_deg = -5.0", "light.sun_elevation_deg"),
            ("sun_azimuth_deg = 360.0", "light.sun_azimuth_deg"),
            ("variation = 1.5", "light.variation"),
            ("sun_height = 3.0", "sun_height"),
        ] {
            let text = format!("{base}\n[light]\n{light}\n");
            let err = Scenario::parse(&text, "x.toml").expect_err(light);
            assert!(err.to_string().contains(field), "{light}: {err}");
        }
        let text = format!("{base}\n[light]\nsun_elevation_deg = 12.0\nvariation = 0.4\n");
        let s = Scenario::parse(&text, "x.toml").expect("valid light");
        assert_eq!(s.light.sun_elevation_deg, 12.0);
        assert_eq!(s.light.sun_azimuth_deg, 315.0);
        assert_eq!(
            Scenario::parse(&s.to_toml(), "again").expect("round trip"),
            s
        );
    }

    /// A lens's distortion reads from the file, is checked, and is
    /// written back only where it is set.
    #[test]
    fn camera_distortion_is_checked_and_round_trips() {
        let base = Scenario::load("haul-road-short")
            .expect("builtin")
            .to_toml();
        assert!(!base.contains("distortion"), "no distortion is written");
        // The cameras go in as an array of tables.
        let base = base.replace("camera = []\n", "");
        let camera = "[[camera]]\nid = \"front\"\nmount_xyz = [9.0, 0.0, 4.0]\n\
                      mount_rpy_deg = [0.0, 0.0, 0.0]\nwidth = 640\nheight = 360\n\
                      hfov_deg = 90.0\nrate_hz = 2.0\n";
        let lens = format!("{base}\n{camera}distortion = [-0.25, 0.07, 0.001, -0.001, 0.0]\n");
        let s = Scenario::parse(&lens, "x.toml").expect("a valid lens");
        assert_eq!(s.camera[0].distortion, [-0.25, 0.07, 0.001, -0.001, 0.0]);
        assert_eq!(
            Scenario::parse(&s.to_toml(), "again").expect("round trip"),
            s
        );
        for (d, says) in [
            ("[-0.9, 0.0, 0.0, 0.0, 0.0]", "fold"),
            ("[-0.2, 0.0]", "length 5"),
        ] {
            let text = format!("{base}\n{camera}distortion = {d}\n");
            let e = Scenario::parse(&text, "x.toml").expect_err(d).to_string();
            assert!(e.contains(says), "{d}: {e}");
        }
        let text = format!("{base}\n{camera}distortion = [-0.9, 0.0, 0.0, 0.0, 0.0]\n");
        let e = Scenario::parse(&text, "x.toml")
            .expect_err("folds")
            .to_string();
        assert!(e.contains("camera[0].distortion"), "{e}");
    }

    /// A beam table reads from the file (one angle a beam, in ring
    /// order), is checked, and is written back only where it is set.
    #[test]
    fn a_lidar_beam_table_is_checked_and_round_trips() {
        let base = include_str!("../scenarios/haul-road-short.toml");
        assert!(
            !Scenario::parse(base, "x.toml")
                .expect("builtin")
                .to_toml()
                .contains("beam_altitudes_deg"),
            "no table is written"
        );
        let with = |table: &str| base.replacen("beams = 128", &format!("beams = 4\n{table}"), 1);
        let s = Scenario::parse(
            &with("beam_altitudes_deg = [10.0, 2.0, -1.0, -16.5]"),
            "x.toml",
        )
        .expect("a valid table");
        assert_eq!(s.lidar[0].beam_altitudes_deg, [10.0, 2.0, -1.0, -16.5]);
        assert_eq!(
            Scenario::parse(&s.to_toml(), "again").expect("round trip"),
            s
        );
        for (table, says) in [
            (
                "beam_altitudes_deg = [1.0, 2.0, 3.0]",
                "has 3 angles for 4 beams",
            ),
            (
                "beam_altitudes_deg = [1.0, 2.0, 2.0, 3.0]",
                "strictly descending",
            ),
            (
                "beam_altitudes_deg = [3.0, 1.0, 2.0, -3.0]",
                "strictly descending",
            ),
            (
                "beam_altitudes_deg = [95.0, 1.0, 0.0, -3.0]",
                "angle 0 (95)",
            ),
        ] {
            let e = Scenario::parse(&with(table), "x.toml")
                .expect_err(table)
                .to_string();
            assert!(
                e.contains("lidar[0].beam_altitudes_deg") && e.contains(says),
                "{table}: {e}"
            );
        }
    }

    #[test]
    fn toml_round_trips() {
        for name in builtin_names() {
            let s = Scenario::load(name).expect(name);
            assert_eq!(
                Scenario::parse(&s.to_toml(), "round trip").expect("parses"),
                s
            );
        }
    }

    #[test]
    fn work_zone_errors_name_the_field() {
        let base = Scenario::load("haul-road-short")
            .expect("builtin")
            .to_toml();
        for (zone, field) in [
            ("s_m = 10.0\nlength_m = 60.0", "work_zone[0].s_m"),
            ("s_m = 400.0\nlength_m = 60.0", "work_zone[0].s_m"),
            ("s_m = 200.0\nlength_m = 5.0", "work_zone[0].length_m"),
        ] {
            let text = format!("{base}\n[[work_zone]]\n{zone}\n");
            let e = Scenario::parse(&text, "t.toml")
                .expect_err("invalid")
                .to_string();
            assert!(e.contains(field), "{e}");
        }
        let ok = format!("{base}\n[[work_zone]]\ns_m = 200.0\nlength_m = 60.0\n");
        let s = Scenario::parse(&ok, "t.toml").expect("valid");
        assert_eq!(
            Scenario::parse(&s.to_toml(), "again").expect("round trip"),
            s
        );
    }

    #[test]
    fn loader_errors_name_the_field_and_a_wheel_loader_round_trips() {
        let cycle = Scenario::load("haul-cycle-wheel-loader").expect("builtin");
        let load = cycle.loading_area.as_ref().expect("a loading area");
        assert_eq!(load.loader, LoadingTool::WheelLoader);
        assert_eq!(
            Scenario::parse(&cycle.to_toml(), "again").expect("round trip"),
            cycle
        );
        // The shovel is the default and is not written out.
        let shovel = Scenario::load("haul-cycle").expect("builtin");
        assert!(!shovel.to_toml().contains("loader"));
        let base = Scenario::load("haul-road-short")
            .expect("builtin")
            .to_toml();
        for (areas, field, why) in [
            (
                "[loading_area]\nloader = \"wheel-loader\"\n",
                "loading_area.loader",
                "[dumping_area]",
            ),
            (
                "[loading_area]\n\n[dumping_area]\nloader = \"wheel-loader\"\n",
                "dumping_area.loader",
                "only a loading_area",
            ),
            (
                "[loading_area]\nloader = \"dozer\"\n",
                "loader",
                "wheel-loader",
            ),
        ] {
            let e = Scenario::parse(&format!("{base}\n{areas}"), "t.toml")
                .expect_err("invalid")
                .to_string();
            assert!(e.contains(field) && e.contains(why), "{e}");
        }
    }

    #[test]
    fn road_patch_errors_name_the_field() {
        let base = Scenario::load("haul-road-short")
            .expect("builtin")
            .to_toml();
        for (patch, field) in [
            (
                "s_m = -1.0\nlength_m = 60.0\ncondition = \"wet\"",
                "road_patch[0].s_m",
            ),
            (
                "s_m = 480.0\nlength_m = 60.0\ncondition = \"wet\"",
                "road_patch[0].s_m",
            ),
            (
                "s_m = 200.0\nlength_m = 2.0\ncondition = \"wet\"",
                "road_patch[0].length_m",
            ),
            (
                "s_m = 200.0\nlength_m = 60.0\ncondition = \"icy\"",
                "unknown variant `icy`",
            ),
            ("s_m = 200.0\nlength_m = 60.0", "condition"),
        ] {
            let text = format!("{base}\n[[road_patch]]\n{patch}\n");
            let e = Scenario::parse(&text, "t.toml")
                .expect_err("invalid")
                .to_string();
            assert!(e.contains(field), "{e}");
        }
        let ok = format!(
            "{base}\n[[road_patch]]\ns_m = 200.0\nlength_m = 60.0\ncondition = \"muddy\"\n"
        );
        let s = Scenario::parse(&ok, "t.toml").expect("valid");
        assert_eq!(s.road_patch[0].condition, RoadCondition::Muddy);
        assert_eq!(
            Scenario::parse(&s.to_toml(), "again").expect("round trip"),
            s
        );
    }

    #[test]
    fn junction_errors_name_the_field() {
        let base = Scenario::load("haul-road-junction")
            .expect("builtin")
            .to_toml();
        let (head, _) = base.split_once("[junction]").expect("has a junction");
        for (junction, field) in [
            ("s_m = 30.0", "junction.s_m"),
            ("s_m = 250.0\nangle_deg = 30.0", "junction.angle_deg"),
            ("s_m = 250.0\narm_m = 20.0", "junction.arm_m"),
            (
                "s_m = 250.0\nspeed_limit_kmh = 0.0",
                "junction.speed_limit_kmh",
            ),
            ("s_m = 250.0\npriority = \"left\"", "priority"),
            ("s_m = 250.0\narms = \"up\"", "arms"),
            (
                "s_m = 250.0\narms = \"left\"\nturn_share = 1.5",
                "junction.turn_share",
            ),
        ] {
            let text = format!("{head}\n[junction]\n{junction}\n");
            let e = Scenario::parse(&text, "t.toml")
                .expect_err("invalid")
                .to_string();
            assert!(e.contains(field), "{e}");
        }
        // Crossing traffic needs a crossing road.
        let e = Scenario::parse(head, "t.toml")
            .expect_err("no junction")
            .to_string();
        assert!(e.contains("traffic.crossing_per_km"), "{e}");
        // So does a route that turns; and it ends on the crossing road,
        // not at a dumping area.
        let straight_road = head.replace("crossing_per_km = 2.0", "crossing_per_km = 0.0");
        let e = Scenario::parse(
            &format!("{straight_road}\n[route]\nturn = \"left\"\n"),
            "t.toml",
        )
        .expect_err("nothing to turn onto")
        .to_string();
        assert!(e.contains("route.turn") && e.contains("[junction]"), "{e}");
        let e = Scenario::parse(
            &format!("{base}\n[dumping_area]\nlength_m = 60.0\n\n[route]\nturn = \"left\"\n"),
            "t.toml",
        )
        .expect_err("a turn away from the dump")
        .to_string();
        assert!(e.contains("route.turn") && e.contains("dumping"), "{e}");
        let e = Scenario::parse(&format!("{base}\n[route]\nturn = \"back\"\n"), "t.toml")
            .expect_err("no such turn")
            .to_string();
        assert!(e.contains("turn"), "{e}");
        let turning = Scenario::load("haul-road-left-turn").expect("builtin");
        assert_eq!(turning.route.turn, RouteTurn::Left);
        assert_eq!(
            Scenario::parse(&turning.to_toml(), "again").expect("round trip"),
            turning
        );
        let s = Scenario::parse(&base, "t.toml").expect("valid");
        assert_eq!(
            Scenario::parse(&s.to_toml(), "again").expect("round trip"),
            s
        );
    }

    #[test]
    fn traffic_and_obstacle_errors_name_the_field() {
        let base = include_str!("../scenarios/haul-road-short.toml");
        let cases = [
            (
                base.replace("oncoming_per_km = 4.0", "oncoming_per_km = -1.0"),
                "traffic.oncoming_per_km",
            ),
            (
                base.replace("light_vehicle_share = 0.25", "light_vehicle_share = 2.0"),
                "traffic.light_vehicle_share",
            ),
            (
                format!("{base}\n[[obstacle]]\nkind = \"boulder\"\ns_m = 900.0\nlateral_m = 0.0\n"),
                "obstacle[0].s_m",
            ),
            (
                format!("{base}\n[[obstacle]]\nkind = \"boulder\"\ns_m = 90.0\nlateral_m = 30.0\n"),
                "obstacle[0].lateral_m",
            ),
            (
                format!("{base}\n[[obstacle]]\nkind = \"meteor\"\ns_m = 90.0\nlateral_m = 0.0\n"),
                "meteor",
            ),
            (
                base.replace("traffic_side = \"right\"", "traffic_side = \"middle\""),
                "middle",
            ),
            (
                base.replace(
                    "traffic_side = \"right\"",
                    "traffic_side = \"right\"\ncondition = \"icy\"",
                ),
                "icy",
            ),
        ];
        for (text, field) in cases {
            let err = Scenario::parse(&text, "x.toml").expect_err(field);
            assert!(err.to_string().contains(field), "{field}: {err}");
        }
        // A valid obstacle round-trips through TOML.
        let ok = format!(
            "{base}\n[[obstacle]]\nkind = \"broken-down-truck\"\ns_m = 90.0\nlateral_m = -7.0\n"
        );
        let s = Scenario::parse(&ok, "ok.toml").expect("valid");
        assert_eq!(s.obstacle[0].kind, ObstacleKind::BrokenDownTruck);
        assert_eq!(Scenario::parse(&s.to_toml(), "rt").expect("round trip"), s);
    }

    #[test]
    fn missing_file_lists_builtins() {
        let err = Scenario::load("/no/such/scenario.toml").expect_err("missing");
        assert!(err.to_string().contains("haul-road-short"), "{err}");
    }
}
