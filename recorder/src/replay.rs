//! Replay: re-publishes a recorded session onto Zenoh with its original
//! timing (scaled by a rate factor), from a start offset, optionally looped
//! and filtered by topic, under a new session id so a replay never collides
//! with a live run. Like `ros2 bag play`, for MineLoop's protocol.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use mineloop_protocol::v1::Clock;
use mineloop_protocol::{Attachment, Keys, Topic, ZenohArgs, decode};
use zenoh::Wait;

use crate::info::InfoError;
use crate::read::{LoggedMessage, mcap_topic, read_messages_lenient};

/// What to replay and how.
#[derive(Clone, Debug)]
pub struct ReplayOptions {
    /// The recording.
    pub file: PathBuf,
    /// Session id to publish under.
    pub session: String,
    /// Speed factor: 2.0 plays twice as fast; infinity as fast as possible.
    pub rate: f64,
    /// Start again from the offset when the end is reached.
    pub looped: bool,
    /// Seconds of log time to skip from the start.
    pub start_offset_s: f64,
    /// Topic globs (`*` within a level, `**` across levels); empty = all.
    pub topics: Vec<String>,
    /// Zenoh options (router listening on loopback by default).
    pub zenoh: ZenohArgs,
    /// Roles whose liveliness must be seen before the first message.
    pub wait_for: Vec<String>,
    /// How long to wait for them.
    pub startup_timeout: Duration,
}

/// What a replay did.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplaySummary {
    /// Messages published.
    pub messages: u64,
    /// Passes over the log.
    pub passes: u64,
    /// Set when the log was damaged or cut: what stopped the read.
    pub truncated: Option<String>,
    /// Log time covered by one pass (s).
    pub log_span_s: f64,
    /// Wall time of the replay (s).
    pub wall_s: f64,
}

/// A replay that cannot run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The log is unreadable.
    #[error(transparent)]
    Log(#[from] InfoError),
    /// Invalid options.
    #[error("{0}")]
    Options(String),
    /// Zenoh setup or publishing failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// Bad Zenoh configuration.
    #[error(transparent)]
    Config(#[from] mineloop_protocol::ConfigError),
    /// A role never appeared.
    #[error(transparent)]
    Wait(#[from] mineloop_protocol::WaitError),
}

fn zerr(e: impl std::fmt::Display) -> ReplayError {
    ReplayError::Zenoh(e.to_string())
}

/// The endpoint a replay listens on by default: where a simulator would.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// Whether `topic` matches `pattern`: `*` matches within one level, `**`
/// across levels, `?` one character.
pub fn glob_match(pattern: &str, topic: &str) -> bool {
    fn go(p: &[u8], t: &[u8]) -> bool {
        match p {
            [] => t.is_empty(),
            [b'*', b'*', rest @ ..] => (0..=t.len()).any(|i| go(rest, &t[i..])),
            [b'*', rest @ ..] => (0..=t.len())
                .take_while(|&i| i == 0 || t[i - 1] != b'/')
                .any(|i| go(rest, &t[i..])),
            [b'?', rest @ ..] => !t.is_empty() && t[0] != b'/' && go(rest, &t[1..]),
            [c, rest @ ..] => t.first() == Some(c) && go(rest, &t[1..]),
        }
    }
    go(pattern.as_bytes(), topic.as_bytes())
}

/// The messages of one pass: selected by topic, from the offset on.
fn selection(all: &[LoggedMessage], opts: &ReplayOptions) -> Vec<usize> {
    let t0 = all.iter().map(|m| m.log_time).min().unwrap_or(0);
    let from = t0 + (opts.start_offset_s * 1e9) as u64;
    (0..all.len())
        .filter(|&i| all[i].log_time >= from)
        .filter(|&i| {
            opts.topics.is_empty() || opts.topics.iter().any(|g| glob_match(g, &all[i].topic))
        })
        .collect()
}

/// Replays `opts.file` until done (or forever with `looped`) or `stop` is set.
pub fn replay(opts: &ReplayOptions, stop: &AtomicBool) -> Result<ReplaySummary, ReplayError> {
    if opts.rate.is_nan() || opts.rate <= 0.0 {
        return Err(ReplayError::Options(format!(
            "--rate must be > 0 (inf for as fast as possible), got {}",
            opts.rate
        )));
    }
    if !(opts.start_offset_s >= 0.0 && opts.start_offset_s.is_finite()) {
        return Err(ReplayError::Options(format!(
            "--start-offset must be a non-negative number of seconds, got {}",
            opts.start_offset_s
        )));
    }
    let keys =
        Keys::new(&opts.session).map_err(|e| ReplayError::Options(format!("--session: {e}")))?;
    let (all, truncated) = read_messages_lenient(&opts.file)?;
    if let Some(t) = &truncated {
        tracing::warn!("replaying up to the damage: {t}");
    }
    let picked = selection(&all, opts);
    if picked.is_empty() {
        return Err(ReplayError::Options(format!(
            "nothing to replay in {}: no message matches --topics {:?} after --start-offset {}",
            opts.file.display(),
            opts.topics,
            opts.start_offset_s
        )));
    }
    let span_ns = all[picked[picked.len() - 1]].log_time - all[picked[0]].log_time;

    let mut config = mineloop_protocol::zenoh_config(&opts.zenoh, &[DEFAULT_LISTEN])?;
    if opts.zenoh.zenoh_config.is_none() {
        // Like the simulator it stands in for, the replayer is the hub.
        config.insert_json5("mode", "\"router\"").map_err(zerr)?;
    }
    let session = zenoh::open(config).wait().map_err(zerr)?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive("replay"))
        .wait()
        .map_err(zerr)?;
    mineloop_protocol::wait_for_roles(&session, &keys, &opts.wait_for, opts.startup_timeout, stop)?;

    let clock_topic = mcap_topic(&Topic::Clock);
    let mut pubs = mineloop_protocol::Publishers::new(&session);
    let start = Instant::now();
    let mut messages = 0u64;
    let mut passes = 0u64;
    'outer: loop {
        passes += 1;
        let pass_start = Instant::now();
        let t0 = all[picked[0]].log_time;
        let mut tick = 0u64;
        for &i in &picked {
            if stop.load(Ordering::Relaxed) {
                break 'outer;
            }
            let m = &all[i];
            if opts.rate.is_finite() {
                let due = Duration::from_secs_f64((m.log_time - t0) as f64 * 1e-9 / opts.rate);
                if let Some(wait) = due.checked_sub(pass_start.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
            if m.topic == clock_topic
                && let Ok(c) = decode::<Clock>(&m.data)
            {
                tick = c.stamp.map_or(tick, |s| s.tick);
            }
            let key = format!("{}/{}", keys.prefix(), m.topic.trim_start_matches('/'));
            let att = Attachment {
                tick,
                sim_time_ns: m.log_time,
            };
            pubs.put(&key, m.data.clone(), att).map_err(zerr)?;
            messages += 1;
        }
        if !opts.looped {
            break;
        }
    }
    drop(pubs);
    session.close().wait().map_err(zerr)?;
    Ok(ReplaySummary {
        messages,
        passes,
        truncated,
        log_span_s: span_ns as f64 * 1e-9,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs_match_within_and_across_levels() {
        assert!(glob_match("/sim/*", "/sim/ego"));
        assert!(!glob_match("/sim/*", "/sensor/lidar/top"));
        assert!(!glob_match("/*", "/sim/ego"));
        assert!(glob_match("/sensor/**", "/sensor/lidar/lidar_top"));
        assert!(glob_match("**", "/anything/at/all"));
        assert!(glob_match("/sim/eg?", "/sim/ego"));
        assert!(!glob_match("/sim/e?", "/sim/ego"));
        assert!(glob_match("/sim/ego", "/sim/ego"));
        assert!(!glob_match("/sim/ego", "/sim/egos"));
    }
}
