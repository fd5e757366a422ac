//! The key-expression scheme: every key of a MineLoop session is built here.
//!
//! All keys live under `mineloop/<session>/`. A session id isolates runs, so
//! two episodes on one machine never cross-talk. Privileged ground truth lives
//! under `mineloop/<session>/gt/`, which a non-privileged policy never
//! subscribes to.

use std::fmt;

/// Root of every MineLoop key.
pub const ROOT: &str = "mineloop";

/// A session id or sensor id that is not a valid single key chunk.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum KeyError {
    /// The id is empty or has characters outside `[A-Za-z0-9_-]`.
    #[error("invalid {what} {id:?}: use 1-64 characters from [A-Za-z0-9_-]")]
    InvalidId {
        /// What the id names (`session id`, `sensor id`).
        what: &'static str,
        /// The rejected id.
        id: String,
    },
}

fn check_id(what: &'static str, id: &str) -> Result<(), KeyError> {
    let ok = !id.is_empty()
        && id.len() <= 64
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(KeyError::InvalidId {
            what,
            id: id.to_string(),
        })
    }
}

/// A topic of a session: what a key carries, independent of the session.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// `sim/clock`: `mineloop.v1.Clock`, first message of every tick.
    Clock,
    /// `sim/ego`: `mineloop.v1.EgoState`.
    Ego,
    /// `sim/navigation`: `mineloop.v1.NavigationCommand`.
    Navigation,
    /// `sim/route`: `mineloop.v1.Route`, at episode start; also a queryable.
    Route,
    /// `sim/bundle`: `mineloop.v1.FrameBundle`, last message of every tick.
    Bundle,
    /// `sim/status`: `mineloop.v1.EpisodeStatus`.
    Status,
    /// `sim/events`: `mineloop.v1.EpisodeEvent`.
    Events,
    /// `sim/applied_control`: `mineloop.v1.AppliedControl`.
    AppliedControl,
    /// `sim/tf`: `foxglove.FrameTransforms` (world to ego, ego to sensors).
    Transforms,
    /// `sim/scenario`: `mineloop.v1.ScenarioDescription`, once at start.
    Scenario,
    /// `sensor/lidar/<id>`: `foxglove.PointCloud` in the sensor frame.
    Lidar(String),
    /// `sensor/camera/<id>/image`: `foxglove.RawImage`.
    CameraImage(String),
    /// `sensor/camera/<id>/compressed`: `foxglove.CompressedImage`.
    CameraCompressed(String),
    /// `sensor/camera/<id>/calibration`: `foxglove.CameraCalibration`.
    CameraCalibration(String),
    /// `policy/control`: `mineloop.v1.Control`, from the policy.
    Control,
    /// `gt/scene`: `foxglove.SceneUpdate`, privileged scene geometry.
    GtScene,
    /// `gt/agents`: `mineloop.v1.AgentStates`, every agent each tick.
    GtAgents,
    /// `gt/agents/scene`: `foxglove.SceneUpdate`, the agents as boxes each
    /// tick (for Foxglove's 3-D view).
    GtAgentsScene,
    /// `gt/occupancy`: `foxglove.VoxelGrid`, the semantic occupancy with
    /// its visibility mask, on keyframes when the scenario enables it.
    GtOccupancy,
}

impl Topic {
    /// Key suffix below `mineloop/<session>/`.
    pub fn suffix(&self) -> String {
        match self {
            Topic::Clock => "sim/clock".into(),
            Topic::Ego => "sim/ego".into(),
            Topic::Navigation => "sim/navigation".into(),
            Topic::Route => "sim/route".into(),
            Topic::Bundle => "sim/bundle".into(),
            Topic::Status => "sim/status".into(),
            Topic::Events => "sim/events".into(),
            Topic::AppliedControl => "sim/applied_control".into(),
            Topic::Transforms => "sim/tf".into(),
            Topic::Scenario => "sim/scenario".into(),
            Topic::Lidar(id) => format!("sensor/lidar/{id}"),
            Topic::CameraImage(id) => format!("sensor/camera/{id}/image"),
            Topic::CameraCompressed(id) => format!("sensor/camera/{id}/compressed"),
            Topic::CameraCalibration(id) => format!("sensor/camera/{id}/calibration"),
            Topic::Control => "policy/control".into(),
            Topic::GtScene => "gt/scene".into(),
            Topic::GtAgents => "gt/agents".into(),
            Topic::GtAgentsScene => "gt/agents/scene".into(),
            Topic::GtOccupancy => "gt/occupancy".into(),
        }
    }

    /// Parses a key suffix (below `mineloop/<session>/`).
    pub fn parse(suffix: &str) -> Option<Topic> {
        let parts: Vec<&str> = suffix.split('/').collect();
        let t = match parts.as_slice() {
            ["sim", "clock"] => Topic::Clock,
            ["sim", "ego"] => Topic::Ego,
            ["sim", "navigation"] => Topic::Navigation,
            ["sim", "route"] => Topic::Route,
            ["sim", "bundle"] => Topic::Bundle,
            ["sim", "status"] => Topic::Status,
            ["sim", "events"] => Topic::Events,
            ["sim", "applied_control"] => Topic::AppliedControl,
            ["sim", "tf"] => Topic::Transforms,
            ["sim", "scenario"] => Topic::Scenario,
            ["sensor", "lidar", id] => Topic::Lidar(valid(id)?),
            ["sensor", "camera", id, "image"] => Topic::CameraImage(valid(id)?),
            ["sensor", "camera", id, "compressed"] => Topic::CameraCompressed(valid(id)?),
            ["sensor", "camera", id, "calibration"] => Topic::CameraCalibration(valid(id)?),
            ["policy", "control"] => Topic::Control,
            ["gt", "scene"] => Topic::GtScene,
            ["gt", "agents"] => Topic::GtAgents,
            ["gt", "agents", "scene"] => Topic::GtAgentsScene,
            ["gt", "occupancy"] => Topic::GtOccupancy,
            _ => return None,
        };
        Some(t)
    }

    /// Full protobuf name of the message this topic carries.
    pub fn schema_name(&self) -> &'static str {
        match self {
            Topic::Clock => "mineloop.v1.Clock",
            Topic::Ego => "mineloop.v1.EgoState",
            Topic::Navigation => "mineloop.v1.NavigationCommand",
            Topic::Route => "mineloop.v1.Route",
            Topic::Bundle => "mineloop.v1.FrameBundle",
            Topic::Status => "mineloop.v1.EpisodeStatus",
            Topic::Events => "mineloop.v1.EpisodeEvent",
            Topic::AppliedControl => "mineloop.v1.AppliedControl",
            Topic::Transforms => "foxglove.FrameTransforms",
            Topic::Scenario => "mineloop.v1.ScenarioDescription",
            Topic::Lidar(_) => "foxglove.PointCloud",
            Topic::CameraImage(_) => "foxglove.RawImage",
            Topic::CameraCompressed(_) => "foxglove.CompressedImage",
            Topic::CameraCalibration(_) => "foxglove.CameraCalibration",
            Topic::Control => "mineloop.v1.Control",
            Topic::GtScene | Topic::GtAgentsScene => "foxglove.SceneUpdate",
            Topic::GtAgents => "mineloop.v1.AgentStates",
            Topic::GtOccupancy => "foxglove.VoxelGrid",
        }
    }

    /// Whether the topic is privileged ground truth (hidden from policies).
    pub fn is_privileged(&self) -> bool {
        matches!(
            self,
            Topic::GtScene | Topic::GtAgents | Topic::GtAgentsScene | Topic::GtOccupancy
        )
    }
}

fn valid(id: &str) -> Option<String> {
    check_id("sensor id", id).ok().map(|_| id.to_string())
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.suffix())
    }
}

/// Builds the keys of one session.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Keys {
    session: String,
}

impl Keys {
    /// Keys for `session`, which must be 1-64 characters of `[A-Za-z0-9_-]`.
    pub fn new(session: &str) -> Result<Self, KeyError> {
        check_id("session id", session)?;
        Ok(Self {
            session: session.to_string(),
        })
    }

    /// The session id.
    pub fn session(&self) -> &str {
        &self.session
    }

    /// `mineloop/<session>`.
    pub fn prefix(&self) -> String {
        format!("{ROOT}/{}", self.session)
    }

    /// The full key of a topic.
    pub fn key(&self, topic: &Topic) -> String {
        format!("{ROOT}/{}/{}", self.session, topic.suffix())
    }

    /// `mineloop/<session>/**`: every key of the session (what a recorder takes).
    pub fn all(&self) -> String {
        format!("{ROOT}/{}/**", self.session)
    }

    /// `mineloop/<session>/sensor/**`: every sensor payload.
    pub fn all_sensors(&self) -> String {
        format!("{ROOT}/{}/sensor/**", self.session)
    }

    /// Liveliness token of a process role (`sim`, `policy`, `recorder`).
    pub fn alive(&self, role: &str) -> String {
        format!("{ROOT}/{}/alive/{role}", self.session)
    }

    /// Splits a full key of this session into its topic; `None` for keys of
    /// other sessions and for keys this scheme does not define.
    pub fn topic_of(&self, key: &str) -> Option<Topic> {
        Topic::parse(self.suffix_of(key)?)
    }

    /// The key suffix below `mineloop/<session>/`, for any key of this session.
    pub fn suffix_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        key.strip_prefix(ROOT)?
            .strip_prefix('/')?
            .strip_prefix(self.session.as_str())?
            .strip_prefix('/')
    }
}

/// One topic of every kind, for tests.
#[cfg(test)]
pub(crate) fn all_topics() -> Vec<Topic> {
    vec![
        Topic::Clock,
        Topic::Ego,
        Topic::Navigation,
        Topic::Route,
        Topic::Bundle,
        Topic::Status,
        Topic::Events,
        Topic::AppliedControl,
        Topic::Transforms,
        Topic::Scenario,
        Topic::Lidar("lidar_top".into()),
        Topic::CameraImage("cam_front".into()),
        Topic::CameraCompressed("cam_front".into()),
        Topic::CameraCalibration("cam_front".into()),
        Topic::Control,
        Topic::GtScene,
        Topic::GtAgents,
        Topic::GtAgentsScene,
        Topic::GtOccupancy,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_round_trips_through_its_key() {
        let keys = Keys::new("run-1").expect("valid");
        for t in all_topics() {
            let key = keys.key(&t);
            assert!(key.starts_with("mineloop/run-1/"), "{key}");
            assert_eq!(keys.topic_of(&key), Some(t.clone()), "{key}");
        }
    }

    #[test]
    fn other_sessions_do_not_match() {
        let a = Keys::new("a").expect("valid");
        let ab = Keys::new("ab").expect("valid");
        let key = ab.key(&Topic::Clock);
        assert_eq!(a.topic_of(&key), None);
        assert_eq!(a.suffix_of(&key), None);
    }

    #[test]
    fn bad_session_ids_are_rejected() {
        for bad in ["", "a/b", "a*", "with space", "$", &"x".repeat(65)] {
            assert!(Keys::new(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn only_gt_is_privileged() {
        for t in all_topics() {
            assert_eq!(t.is_privileged(), t.suffix().starts_with("gt/"), "{t}");
        }
    }
}
