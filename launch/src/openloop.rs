//! Open-loop evaluation of a policy against a log: the logged session is
//! replayed tick by tick to a real policy process (route queryable included,
//! the logged controls left out), the replayer waits for the policy's answer
//! to each tick, and the answers are compared with the controls that were
//! applied when the log was driven.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use mineloop_protocol::v1::{AppliedControl, Clock, Control, EpisodeState, EpisodeStatus};
use mineloop_protocol::{Attachment, Keys, Topic, ZenohArgs, decode, zenoh_config};
use mineloop_recorder::read::mcap_topic;
use zenoh::Wait;

/// How a policy's answers compare with what was driven.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenLoopReport {
    /// Ticks replayed.
    pub ticks: usize,
    /// Ticks the policy answered in time.
    pub answered: usize,
    /// Mean absolute difference to the logged applied control.
    pub mae_steer: f64,
    /// Mean absolute throttle difference.
    pub mae_throttle: f64,
    /// Mean absolute brake difference.
    pub mae_brake: f64,
    /// Largest absolute steering difference.
    pub max_steer: f64,
    /// Tick of the largest steering difference.
    pub max_steer_tick: u64,
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn zerr(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// Replays `log` to the policy `policy` (a `mineloop-policy` process from
/// `bin_dir`) and compares its controls with the logged ones.
pub fn evaluate(
    log: &Path,
    policy: &str,
    bin_dir: &Path,
    per_tick: Duration,
) -> anyhow::Result<OpenLoopReport> {
    let (msgs, damage) = mineloop_recorder::read_messages_lenient(log)?;
    if let Some(d) = damage {
        tracing::warn!("evaluating up to the damage: {d}");
    }
    let (route, applied) = (
        mcap_topic(&Topic::Route),
        mcap_topic(&Topic::AppliedControl),
    );
    let route_bytes = msgs
        .iter()
        .find(|m| m.topic == route)
        .map(|m| m.data.clone())
        .ok_or_else(|| {
            anyhow::anyhow!("{}: no {route} message to give the policy", log.display())
        })?;
    let logged: BTreeMap<u64, AppliedControl> = msgs
        .iter()
        .filter(|m| m.topic == applied)
        .filter_map(|m| decode::<AppliedControl>(&m.data).ok())
        .filter_map(|a| a.stamp.map(|s| (s.tick, a.clone())))
        .collect();
    let (ticks, closing) = group_ticks(&msgs);
    let session = format!("openloop-{}-{}", std::process::id(), crate::free_port()?);
    let keys = Keys::new(&session)?;
    let endpoint = format!("tcp/127.0.0.1:{}", crate::free_port()?);
    let args = ZenohArgs {
        listen: vec![endpoint.clone()],
        ..Default::default()
    };
    let mut cfg = zenoh_config(&args, &[])?;
    cfg.insert_json5("mode", "\"router\"").map_err(zerr)?;
    let z = zenoh::open(cfg).wait().map_err(zerr)?;
    let route_key = keys.key(&Topic::Route);
    let _queryable = z
        .declare_queryable(route_key.clone())
        .callback(move |q| {
            let _ = q.reply(route_key.clone(), route_bytes.clone()).wait();
        })
        .wait()
        .map_err(zerr)?;
    let answers = z
        .declare_subscriber(keys.key(&Topic::Control))
        .wait()
        .map_err(zerr)?;
    let _policy = Kill(
        Command::new(bin_dir.join("mineloop-policy"))
            .args([
                "--policy",
                policy,
                "--session",
                &session,
                "--connect",
                &endpoint,
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()?,
    );
    let never = std::sync::atomic::AtomicBool::new(false);
    mineloop_protocol::wait_for_roles(
        &z,
        &keys,
        &["policy".to_string()],
        Duration::from_secs(60),
        &never,
    )?;

    let mut pubs = mineloop_protocol::Publishers::new(&z);
    let mut got: BTreeMap<u64, Control> = BTreeMap::new();
    let mut replayed = 0;
    for (tick, group) in &ticks {
        for &i in group {
            let m = &msgs[i];
            let key = format!("{}/{}", keys.prefix(), m.topic.trim_start_matches('/'));
            let att = Attachment {
                tick: tick.unwrap_or(0),
                sim_time_ns: m.log_time,
            };
            pubs.put(&key, m.data.clone(), att).map_err(zerr)?;
        }
        let Some(tick) = tick.filter(|t| logged.contains_key(t)) else {
            continue; // nothing to answer (before tick 0, the closing status)
        };
        replayed += 1;
        let deadline = std::time::Instant::now() + per_tick;
        while !got.contains_key(&tick) {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                break;
            }
            if let Some(s) = answers.recv_timeout(left).map_err(zerr)?
                && let Ok(c) = decode::<Control>(&s.payload().to_bytes())
            {
                got.insert(c.tick, c);
            }
        }
    }
    // The episode's end goes out once the last tick is answered: a policy
    // node quits on it, and the sim published it right after the last
    // bundle, so replaying it with that tick raced the policy's answer.
    for &i in &closing {
        let m = &msgs[i];
        let key = format!("{}/{}", keys.prefix(), m.topic.trim_start_matches('/'));
        let att = Attachment {
            tick: ticks.last().and_then(|t| t.0).unwrap_or(0),
            sim_time_ns: m.log_time,
        };
        pubs.put(&key, m.data.clone(), att).map_err(zerr)?;
    }

    let mut report = OpenLoopReport {
        ticks: replayed,
        answered: 0,
        mae_steer: 0.0,
        mae_throttle: 0.0,
        mae_brake: 0.0,
        max_steer: 0.0,
        max_steer_tick: 0,
    };
    for (tick, c) in &got {
        let Some(a) = logged.get(tick) else { continue };
        report.answered += 1;
        // Compare as the simulator applies controls: clamped, in f32.
        let applied = |v: f64, lo: f64, hi: f64| v.clamp(lo, hi) as f32 as f64;
        let ds = (applied(c.steer, -1.0, 1.0) - a.steer).abs();
        report.mae_steer += ds;
        report.mae_throttle += (applied(c.throttle, 0.0, 1.0) - a.throttle).abs();
        report.mae_brake += (applied(c.brake, 0.0, 1.0) - a.brake).abs();
        if ds > report.max_steer {
            report.max_steer = ds;
            report.max_steer_tick = *tick;
        }
    }
    let n = report.answered.max(1) as f64;
    report.mae_steer /= n;
    report.mae_throttle /= n;
    report.mae_brake /= n;
    Ok(report)
}

/// Indices of messages by the tick they belong to (`None`: before the first).
type TickGroups = Vec<(Option<u64>, Vec<usize>)>;

/// Indices of the log's messages grouped by the tick they belong to (a clock
/// opens a tick; `None` is what comes before the first clock: route,
/// scenario, scene), and apart from them the episode's closing status. The
/// logged controls are what is being predicted, so they stay out.
fn group_ticks(msgs: &[mineloop_recorder::LoggedMessage]) -> (TickGroups, Vec<usize>) {
    let (clock, control, applied, status) = (
        mcap_topic(&Topic::Clock),
        mcap_topic(&Topic::Control),
        mcap_topic(&Topic::AppliedControl),
        mcap_topic(&Topic::Status),
    );
    let mut ticks: TickGroups = vec![(None, Vec::new())];
    let mut closing = Vec::new();
    for (i, m) in msgs.iter().enumerate() {
        if m.topic == control || m.topic == applied {
            continue;
        }
        if m.topic == status
            && decode::<EpisodeStatus>(&m.data)
                .is_ok_and(|s| s.state == EpisodeState::Finished as i32)
        {
            closing.push(i);
            continue;
        }
        if m.topic == clock
            && let Some(t) = decode::<Clock>(&m.data)
                .ok()
                .and_then(|c| c.stamp)
                .map(|s| s.tick)
        {
            ticks.push((Some(t), Vec::new()));
        }
        if let Some(last) = ticks.last_mut() {
            last.1.push(i);
        }
    }
    (ticks, closing)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mineloop_protocol::encode;
    use mineloop_protocol::v1::Stamp;

    fn msg(topic: &Topic, data: Vec<u8>) -> mineloop_recorder::LoggedMessage {
        mineloop_recorder::LoggedMessage {
            topic: mcap_topic(topic),
            schema: None,
            log_time: 0,
            sequence: 0,
            data,
        }
    }

    fn clock(tick: u64) -> mineloop_recorder::LoggedMessage {
        let c = Clock {
            stamp: Some(Stamp {
                tick,
                ..Default::default()
            }),
            ..Default::default()
        };
        msg(&Topic::Clock, encode(&c))
    }

    fn status(state: EpisodeState) -> mineloop_recorder::LoggedMessage {
        let s = EpisodeStatus {
            state: state as i32,
            ..Default::default()
        };
        msg(&Topic::Status, encode(&s))
    }

    #[test]
    fn the_closing_status_is_held_back_from_the_last_tick_and_controls_left_out() {
        let msgs = vec![
            msg(&Topic::Route, vec![1]),
            status(EpisodeState::Running),
            clock(0),
            msg(&Topic::Bundle, vec![2]),
            msg(&Topic::Control, vec![3]),
            msg(&Topic::AppliedControl, vec![4]),
            clock(1),
            msg(&Topic::Bundle, vec![5]),
            status(EpisodeState::Finished),
        ];
        let (ticks, closing) = group_ticks(&msgs);
        assert_eq!(
            ticks,
            vec![
                (None, vec![0, 1]),
                (Some(0), vec![2, 3]),
                (Some(1), vec![6, 7])
            ]
        );
        assert_eq!(closing, vec![8]);
    }
}
