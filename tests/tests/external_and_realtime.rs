//! `mineloop run` with a policy from outside (the third-party path) and in
//! real-time mode.

use std::time::{Duration, Instant};

use mineloop_protocol::v1::{AppliedControl, Control, FrameBundle, Termination};
use mineloop_protocol::{Attachment, Keys, Topic, decode, encode};
use mineloop_tests::{Run, client, wait_alive};
use zenoh::Wait;

#[test]
fn an_external_policy_drives_an_episode_started_by_mineloop_run() {
    let mut run = Run::start(
        "ext",
        &["--policy", "external", "--time-limit", "3", "--no-lidar"],
    );
    // The "third party": a plain Zenoh client that knows only the protocol.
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
    while answered < 30 && Instant::now() < deadline {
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
            source: "external".into(),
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
