//! Plays back a recorded `ControlScript` (one control per tick from tick 0),
//! then hands over to another policy: the policy side of `mineloop resim`.
//! The simulator is deterministic, so playing the recorded controls back
//! reproduces the recorded run exactly up to the hand-over tick.

use std::path::Path;

use mineloop_protocol::v1::{Control, ControlScript, Route};

use crate::{Observation, Policy};

/// A script that cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScriptError {
    /// Unreadable file.
    #[error("control script {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not a `ControlScript`.
    #[error("control script {path}: {source}")]
    Decode {
        /// The file.
        path: String,
        /// Why.
        source: mineloop_protocol::DecodeError,
    },
}

/// Recorded controls first, then `then`.
pub struct Scripted {
    script: Vec<Control>,
    then: Box<dyn Policy>,
    name: String,
}

impl Scripted {
    /// Plays `script`, then `then`.
    pub fn new(script: Vec<Control>, then: Box<dyn Policy>) -> Scripted {
        let name = format!("scripted-then-{}", then.name());
        Scripted { script, then, name }
    }

    /// Loads a `ControlScript` file.
    pub fn load(path: &Path) -> Result<Vec<Control>, ScriptError> {
        let bytes = std::fs::read(path).map_err(|source| ScriptError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let s: ControlScript =
            mineloop_protocol::decode(&bytes).map_err(|source| ScriptError::Decode {
                path: path.display().to_string(),
                source,
            })?;
        Ok(s.controls)
    }
}

impl Policy for Scripted {
    fn name(&self) -> &str {
        &self.name
    }

    fn reset(&mut self, route: &Route) {
        self.then.reset(route);
    }

    fn act(&mut self, obs: &Observation) -> Control {
        // The next policy sees every tick, so its state (progress along the
        // route, integrators) is current when it takes over.
        let own = self.then.act(obs);
        let tick = obs.bundle.stamp.as_ref().map_or(0, |s| s.tick) as usize;
        match self.script.get(tick) {
            Some(c) => c.clone(),
            None => own,
        }
    }

    fn wants_lidar(&self) -> bool {
        self.then.wants_lidar()
    }
    fn privileged(&self) -> bool {
        self.then.privileged()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mineloop_protocol::v1::FrameBundle;

    struct Constant;
    impl Policy for Constant {
        fn name(&self) -> &str {
            "constant"
        }
        fn reset(&mut self, _: &Route) {}
        fn act(&mut self, _: &Observation) -> Control {
            Control {
                throttle: 0.25,
                ..Default::default()
            }
        }
    }

    fn at(tick: u64) -> Observation {
        Observation {
            bundle: FrameBundle {
                stamp: Some(mineloop_protocol::stamp(tick, 0)),
                ..Default::default()
            },
            lidar: vec![],
            agents: None,
        }
    }

    #[test]
    fn plays_the_script_then_hands_over() {
        let script = vec![
            Control {
                brake: 1.0,
                ..Default::default()
            };
            3
        ];
        let mut p = Scripted::new(script, Box::new(Constant));
        assert_eq!(p.act(&at(0)).brake, 1.0);
        assert_eq!(p.act(&at(2)).brake, 1.0);
        assert_eq!(p.act(&at(3)).throttle, 0.25);
        assert_eq!(p.name(), "scripted-then-constant");
    }

    #[test]
    fn a_bad_script_file_names_the_file() {
        let path = std::env::temp_dir().join(format!("bad-script-{}.bin", std::process::id()));
        std::fs::write(&path, [0xff, 0xff, 0xff]).expect("write");
        let err = Scripted::load(&path).expect_err("not a script").to_string();
        assert!(err.contains(&path.display().to_string()), "{err}");
        let _ = std::fs::remove_file(path);
    }
}
