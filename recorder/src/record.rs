//! Recording a session: subscribe to `mineloop/<session>/**` over Zenoh and
//! write every sample to MCAP until told to stop.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use mineloop_protocol::v1::{EpisodeState, EpisodeStatus};
use mineloop_protocol::{ConfigError, KeyError, Keys, Topic, ZenohArgs, zenoh_config};
use prost::Message;
use zenoh::Wait;

pub use crate::sink::{CreateError, McapSink, SinkError};

/// Endpoint the recorder listens on when no `--listen` is given: a free
/// loopback port.
pub const DEFAULT_LISTEN: &[&str] = &["tcp/127.0.0.1:0"];

/// How often the stop flag and the deadline are checked.
pub const POLL_INTERVAL: Duration = Duration::from_millis(100);

/// Most samples taken from the subscriber queue after a stop was requested
/// (what had already arrived is recorded rather than dropped).
const MAX_DRAIN: usize = 100_000;

/// What to record and when to stop.
#[derive(Clone, Debug)]
pub struct RecordOptions {
    /// Session id: records `mineloop/<session>/**`.
    pub session: String,
    /// The MCAP file to write (parent directories are created).
    pub out: PathBuf,
    /// Zenoh endpoints and configuration.
    pub zenoh: ZenohArgs,
    /// Stop after recording an `EpisodeStatus` whose state is `Finished`.
    pub until_episode_end: bool,
    /// Stop after this much wall-clock time.
    pub max_duration: Option<Duration>,
}

/// Why a recording ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    /// The stop flag was set (a signal, or the caller).
    Stopped,
    /// A finished `EpisodeStatus` was recorded (`until_episode_end`).
    EpisodeEnd,
    /// `max_duration` elapsed.
    MaxDuration,
}

/// What a finished recording holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordSummary {
    /// Messages written.
    pub messages: u64,
    /// Channels (distinct keys) written.
    pub channels: usize,
    /// The MCAP file.
    pub path: PathBuf,
    /// Why the recording ended.
    pub reason: StopReason,
}

/// A recording that failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The session id is not a valid key chunk.
    #[error("{error}")]
    Session {
        /// The key-scheme error (names the rejected id).
        error: KeyError,
    },
    /// The Zenoh configuration could not be built.
    #[error("{error}")]
    Config {
        /// The configuration error.
        error: ConfigError,
    },
    /// A Zenoh operation failed.
    #[error("zenoh: {what} failed: {message}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Zenoh's error message.
        message: String,
    },
    /// The output file could not be created.
    #[error("{error}")]
    Create {
        /// The creation error (names the file).
        error: CreateError,
    },
    /// Writing the MCAP failed.
    #[error("writing {path}: {error}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The write error.
        error: SinkError,
    },
}

fn zenoh_err(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> RecordError {
    let what = what.into();
    move |e| RecordError::Zenoh {
        what,
        message: e.to_string(),
    }
}

/// How long to wait for the next sample: [`POLL_INTERVAL`], or less when
/// `max_duration` (counted from `started`) ends sooner; `None` once it has.
pub(crate) fn next_wait(started: Instant, max_duration: Option<Duration>) -> Option<Duration> {
    match max_duration {
        Some(max) => match max.checked_sub(started.elapsed()) {
            Some(left) if !left.is_zero() => Some(left.min(POLL_INTERVAL)),
            _ => None,
        },
        None => Some(POLL_INTERVAL),
    }
}

/// Whether `payload` on `key` is an `EpisodeStatus` in state `Finished`.
/// A payload that does not decode is not the end of anything.
pub fn is_episode_end(keys: &Keys, key: &str, payload: &[u8]) -> bool {
    keys.topic_of(key) == Some(Topic::Status)
        && EpisodeStatus::decode(payload).is_ok_and(|s| s.state() == EpisodeState::Finished)
}

/// Records session `opts.session` to `opts.out` until `stop` is set (checked
/// every [`POLL_INTERVAL`]), `opts.max_duration` elapses, or, with
/// `opts.until_episode_end`, a finished `EpisodeStatus` has been recorded.
///
/// Uses Zenoh's blocking API. After subscribing it declares the liveliness
/// token `keys.alive("recorder")`, which the simulator waits for. Whatever
/// ends the recording, the file is finished (a valid MCAP) and the session
/// closed before returning.
pub fn record(opts: &RecordOptions, stop: Arc<AtomicBool>) -> Result<RecordSummary, RecordError> {
    let keys = Keys::new(&opts.session).map_err(|error| RecordError::Session { error })?;
    let config =
        zenoh_config(&opts.zenoh, DEFAULT_LISTEN).map_err(|error| RecordError::Config { error })?;
    let mut sink =
        McapSink::create(&opts.out, keys.clone()).map_err(|error| RecordError::Create { error })?;

    let session = match zenoh::open(config).wait() {
        Ok(s) => s,
        Err(e) => {
            // Leave a valid (empty) file behind rather than a torn one.
            let _ = sink.finish();
            return Err(zenoh_err("opening the session")(e));
        }
    };
    tracing::info!(session = %keys.session(), zid = %session.zid(), out = %opts.out.display(), "recording");

    let result = run(&session, &keys, &mut sink, opts, &stop);

    let messages = sink.messages();
    let channels = sink.channels();
    let finished = sink.finish();
    if let Err(e) = session.close().wait() {
        tracing::warn!(error = %e, "closing the zenoh session");
    }
    let reason = result?;
    finished.map_err(|error| RecordError::Write {
        path: opts.out.clone(),
        error,
    })?;
    tracing::info!(messages, channels, ?reason, "recording finished");
    Ok(RecordSummary {
        messages,
        channels,
        path: opts.out.clone(),
        reason,
    })
}

fn run<W: std::io::Write + std::io::Seek>(
    session: &zenoh::Session,
    keys: &Keys,
    sink: &mut McapSink<W>,
    opts: &RecordOptions,
    stop: &AtomicBool,
) -> Result<StopReason, RecordError> {
    let subscriber = session
        .declare_subscriber(keys.all())
        .wait()
        .map_err(zenoh_err(format!("subscribing to {}", keys.all())))?;
    let token = session
        .liveliness()
        .declare_token(keys.alive("recorder"))
        .wait()
        .map_err(zenoh_err(format!(
            "declaring liveliness token {}",
            keys.alive("recorder")
        )))?;

    let status_key = keys.key(&Topic::Status);
    let write = |sink: &mut McapSink<W>, sample: &zenoh::sample::Sample| {
        let key = sample.key_expr().as_str();
        let payload = sample.payload().to_bytes();
        let attachment = sample.attachment().map(|a| a.to_bytes());
        sink.write(key, &payload, attachment.as_deref())
            .map_err(|error| RecordError::Write {
                path: opts.out.clone(),
                error,
            })?;
        Ok::<bool, RecordError>(
            opts.until_episode_end && key == status_key && is_episode_end(keys, key, &payload),
        )
    };

    let started = Instant::now();
    let reason = loop {
        if stop.load(Ordering::SeqCst) {
            break StopReason::Stopped;
        }
        let Some(wait) = next_wait(started, opts.max_duration) else {
            break StopReason::MaxDuration;
        };
        match subscriber.recv_timeout(wait) {
            Ok(Some(sample)) => {
                if write(sink, &sample)? {
                    break StopReason::EpisodeEnd;
                }
            }
            Ok(None) => {}
            Err(e) => return Err(zenoh_err("receiving samples")(e)),
        }
    };

    // Record what already arrived instead of dropping it.
    for _ in 0..MAX_DRAIN {
        match subscriber.try_recv() {
            Ok(Some(sample)) => {
                write(sink, &sample)?;
            }
            _ => break,
        }
    }

    if let Err(e) = token.undeclare().wait() {
        tracing::warn!(error = %e, "undeclaring the liveliness token");
    }
    if let Err(e) = subscriber.undeclare().wait() {
        tracing::warn!(error = %e, "undeclaring the subscriber");
    }
    Ok(reason)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mineloop_protocol::encode;

    #[test]
    fn only_a_finished_status_ends_the_episode() {
        let keys = Keys::new("s").expect("valid");
        let status = keys.key(&Topic::Status);
        let finished = encode(&EpisodeStatus {
            state: EpisodeState::Finished as i32,
            ..Default::default()
        });
        let running = encode(&EpisodeStatus {
            state: EpisodeState::Running as i32,
            ..Default::default()
        });
        assert!(is_episode_end(&keys, &status, &finished));
        assert!(!is_episode_end(&keys, &status, &running));
        assert!(!is_episode_end(&keys, &status, &[0xff, 0xff, 0xff]));
        assert!(!is_episode_end(&keys, &keys.key(&Topic::Ego), &finished));
        let other = Keys::new("other").expect("valid");
        assert!(!is_episode_end(
            &keys,
            &other.key(&Topic::Status),
            &finished
        ));
    }

    #[test]
    fn bad_session_id_is_refused_before_any_file_is_made() {
        let out = std::env::temp_dir().join(format!(
            "mineloop-recorder-badsession-{}.mcap",
            std::process::id()
        ));
        let opts = RecordOptions {
            session: "bad/session".into(),
            out: out.clone(),
            zenoh: ZenohArgs::default(),
            until_episode_end: false,
            max_duration: Some(Duration::from_millis(10)),
        };
        let err = record(&opts, Arc::new(AtomicBool::new(false))).expect_err("invalid id");
        assert!(err.to_string().contains("bad/session"), "{err}");
        assert!(!out.exists());
    }
}
