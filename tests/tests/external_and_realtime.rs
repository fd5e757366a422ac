//! `mineloop run` with a policy from outside (the third-party path) and in
//! real-time mode.

use std::time::{Duration, Instant};

use mineloop_protocol::v1::{AppliedControl, Control, FrameBundle, Termination};
use mineloop_protocol::{Attachment, Keys, Topic, decode, encode};
use mineloop_tests::{Run, client, wait_alive};
use zenoh::Wait;

/// Plays the third party: a plain Zenoh client that knows only the
/// protocol answers up to `ticks` bundles of `run` with steer 0.1 and
/// throttle 0.8 (stamped with the bundle's tick and sim time). Returns how
/// many it answered.
fn drive_externally(run: &Run, ticks: usize, source: &str) -> usize {
    let z = client(&run.endpoint);
    let keys = Keys::new(&run.session).expect("session");
    wait_alive(&z, &keys.alive("sim"), Duration::from_secs(30));
    let bundles = z
        .declare_subscriber(keys.key(&Topic::Bundle))
        .wait()
        .expect("sub");
    let control = z
        .declare_publisher(keys.key(&Topic::Control))
        .wait()
        .expect("pub");
    let _token = z
        .liveliness()
        .declare_token(keys.alive("policy"))
        .wait()
        .expect("token");
    let mut answered = 0;
    let deadline = Instant::now() + Duration::from_secs(60);
    while answered < ticks && Instant::now() < deadline {
        let Ok(Some(s)) = bundles.recv_timeout(Duration::from_millis(500)) else {
            continue;
        };
        let b: FrameBundle = decode(&s.payload().to_bytes()).expect("bundle");
        let st = b.stamp.expect("stamp");
        let ns = st
            .sim_time
            .as_ref()
            .map_or(0, mineloop_protocol::timestamp_to_nanos);
        let c = Control {
            tick: st.tick,
            steer: 0.1,
            throttle: 0.8,
            source: source.into(),
            ..Default::default()
        };
        control
            .put(encode(&c))
            .attachment(
                Attachment {
                    tick: st.tick,
                    sim_time_ns: ns,
                }
                .to_bytes()
                .to_vec(),
            )
            .wait()
            .expect("put");
        answered += 1;
    }
    answered
}

#[test]
fn an_external_policy_drives_an_episode_started_by_mineloop_run() {
    let mut run = Run::start(
        "ext",
        &["--policy", "external", "--time-limit", "3", "--no-lidar"],
    );
    let answered = drive_externally(&run, 30, "external");
    assert_eq!(answered, 30, "30 ticks in 3 s of simulated time");
    let out = run.finish(Duration::from_secs(60));
    assert!(out.contains("termination       timeout"), "{out}");
    let msgs = mineloop_recorder::read_messages(&run.log).expect("log");
    let applied: Vec<AppliedControl> = msgs
        .iter()
        .filter(|m| m.topic == "/sim/applied_control")
        .map(|m| decode(&m.data).expect("applied"))
        .collect();
    assert_eq!(applied.len(), 30);
    assert!(
        applied.iter().all(
            |a| a.status == "ok" && a.received.as_ref().is_some_and(|c| c.source == "external")
        )
    );
}

#[test]
fn realtime_mode_follows_the_wall_clock_and_applies_the_latest_control() {
    let mut run = Run::start(
        "rt",
        &["--mode", "realtime", "--time-limit", "4", "--no-lidar"],
    );
    run.finish(Duration::from_secs(90));
    let st = mineloop_recorder::last_status(&run.log)
        .expect("log")
        .expect("status");
    assert_eq!(st.termination, Termination::Timeout as i32);
    assert_eq!(st.ticks, 40);
    // Real time cannot run ahead of the wall clock.
    assert!(
        st.wall_time_s >= 3.8,
        "4 s simulated in {} s of wall time",
        st.wall_time_s
    );
    let msgs = mineloop_recorder::read_messages(&run.log).expect("log");
    let latest = msgs
        .iter()
        .filter(|m| m.topic == "/sim/applied_control")
        .map(|m| decode::<AppliedControl>(&m.data).expect("applied"))
        .filter(|a| a.status == "latest")
        .count();
    assert!(
        latest >= 30,
        "most ticks applied the policy's latest control ({latest} of 40)"
    );
}

fn eval_replay(log: &std::path::Path) -> String {
    let out = std::process::Command::new(mineloop_tests::bin("mineloop"))
        .args(["eval-replay", &log.display().to_string()])
        .output()
        .expect("run eval-replay");
    mineloop_tests::stdout_of_success(&out)
}

#[test]
fn open_loop_evaluation_matches_the_logged_policy_and_tells_another_apart() {
    // The route follower replayed against its own log answers every tick
    // exactly as it drove.
    let mut own = Run::start("ol-own", &["--time-limit", "4", "--lidar-columns", "16"]);
    own.finish(Duration::from_secs(120));
    let report = eval_replay(&own.log);
    assert!(report.contains("ticks answered    40 of 40"), "{report}");
    assert!(
        report.contains("steer MAE         0.0000 (largest 0.0000"),
        "{report}"
    );
    assert!(report.contains("throttle MAE      0.0000"), "{report}");

    // A log driven by another policy (constant steer 0.1, throttle 0.8)
    // differs from what the route follower would have done.
    let mut ext = Run::start(
        "ol-ext",
        &["--policy", "external", "--time-limit", "2", "--no-lidar"],
    );
    assert_eq!(drive_externally(&ext, 20, "constant"), 20);
    ext.finish(Duration::from_secs(60));
    let report = eval_replay(&ext.log);
    assert!(report.contains("ticks answered    20 of 20"), "{report}");
    assert!(!report.contains("steer MAE         0.0000"), "{report}");
}
