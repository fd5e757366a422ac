//! Re-simulation from a log: recovers the scenario and seed the simulator
//! wrote into the log (`/sim/scenario`) and the controls it applied
//! (`/sim/applied_control`), for `mineloop resim`. The simulator is
//! deterministic, so replaying those controls from tick 0 reproduces the
//! logged run bit for bit up to the hand-over tick.

use std::path::{Path, PathBuf};

use mineloop_protocol::v1::{AppliedControl, Control, ControlScript, ScenarioDescription};
use mineloop_protocol::{Topic, decode, encode};
use mineloop_recorder::read::mcap_topic;

/// Files written for a re-simulation.
#[derive(Clone, Debug)]
pub struct ResimPlan {
    /// Scenario name from the log.
    pub scenario_name: String,
    /// Episode seed from the log.
    pub seed: u64,
    /// The logged scenario as a TOML file.
    pub scenario_file: PathBuf,
    /// The logged controls of ticks `0..from` as a `ControlScript` file.
    pub script_file: PathBuf,
}

/// A log that cannot be re-simulated.
#[derive(Debug, thiserror::Error)]
pub enum ResimError {
    /// Unreadable log.
    #[error(transparent)]
    Log(#[from] mineloop_recorder::InfoError),
    /// Something the re-simulation needs is not in the log.
    #[error("{path}: {message}")]
    Missing {
        /// The log.
        path: PathBuf,
        /// What is missing.
        message: String,
    },
    /// The work files could not be written.
    #[error("{path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// The scenario and seed a log was recorded with, when it holds them.
pub fn logged_scenario(log: &Path) -> Result<Option<(mineloop_sim::Scenario, u64)>, ResimError> {
    let topic = mcap_topic(&Topic::Scenario);
    let Some(desc) = mineloop_recorder::read_messages(log)?
        .iter()
        .find(|m| m.topic == topic)
        .and_then(|m| decode::<ScenarioDescription>(&m.data).ok())
    else {
        return Ok(None);
    };
    let scn = mineloop_sim::Scenario::parse(&desc.toml, &format!("{} ({topic})", log.display()))
        .map_err(|e| ResimError::Missing {
            path: log.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(Some((scn, desc.seed)))
}

/// Reads `log` and writes the scenario and control script for a
/// re-simulation that hands over at tick `from` into `work`.
pub fn prepare(log: &Path, from: u64, work: &Path) -> Result<ResimPlan, ResimError> {
    let missing = |message: String| ResimError::Missing {
        path: log.to_path_buf(),
        message,
    };
    let msgs = mineloop_recorder::read_messages(log)?;
    let scenario_topic = mcap_topic(&Topic::Scenario);
    let desc: ScenarioDescription = msgs
        .iter()
        .find(|m| m.topic == scenario_topic)
        .and_then(|m| decode(&m.data).ok())
        .ok_or_else(|| missing(format!("no {scenario_topic} message: the log was not written by a simulator that records its scenario")))?;
    let applied_topic = mcap_topic(&Topic::AppliedControl);
    let mut controls: Vec<Option<Control>> = vec![None; from as usize];
    for m in msgs.iter().filter(|m| m.topic == applied_topic) {
        let Ok(a) = decode::<AppliedControl>(&m.data) else {
            continue;
        };
        let tick = a.stamp.map_or(u64::MAX, |s| s.tick);
        if tick < from {
            controls[tick as usize] = Some(Control {
                tick,
                steer: a.steer,
                throttle: a.throttle,
                brake: a.brake,
                reverse: a.reverse,
                source: "resim-script".into(),
            });
        }
    }
    let controls: Vec<Control> = controls
        .into_iter()
        .enumerate()
        .map(|(t, c)| {
            c.ok_or_else(|| {
                missing(format!(
                    "no applied control for tick {t}: --from {from} is past what the log holds"
                ))
            })
        })
        .collect::<Result<_, _>>()?;
    std::fs::create_dir_all(work).map_err(|source| ResimError::Write {
        path: work.to_path_buf(),
        source,
    })?;
    let scenario_file = work.join("scenario.toml");
    let script_file = work.join("controls.bin");
    let write = |path: &Path, bytes: &[u8]| {
        std::fs::write(path, bytes).map_err(|source| ResimError::Write {
            path: path.to_path_buf(),
            source,
        })
    };
    write(&scenario_file, desc.toml.as_bytes())?;
    write(&script_file, &encode(&ControlScript { controls }))?;
    Ok(ResimPlan {
        scenario_name: desc.name,
        seed: desc.seed,
        scenario_file,
        script_file,
    })
}
