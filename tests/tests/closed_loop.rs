//! The closed loop across real processes: simulator, recorder and policy as
//! three binaries over Zenoh on loopback, then the MCAP log checked.

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use mineloop_protocol::decode;
use mineloop_protocol::v1::{
    AgentStates, AppliedControl, Clock, Control, EpisodeState, FrameBundle, Termination,
};
use mineloop_tests::{LIGHT_LIDAR, Proc, free_port, unique_session};

#[test]
fn three_processes_drive_the_route_and_the_log_is_consistent() {
    let session = unique_session("loop");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let dir = std::env::temp_dir().join(&session);
    let log = dir.join("run.mcap");
    let log_s = log.display().to_string();

    let mut sim_args = vec![
        "--session",
        &session,
        "--listen",
        &endpoint,
        "--wait-for",
        "policy,recorder",
        "--startup-timeout",
        "60",
    ];
    sim_args.extend_from_slice(LIGHT_LIDAR);
    let mut sim = Proc::start("mineloop-sim", &sim_args);
    let mut rec = Proc::start(
        "mineloop-recorder",
        &[
            "record",
            "--session",
            &session,
            "--out",
            &log_s,
            "--until-episode-end",
            "--connect",
            &endpoint,
        ],
    );
    let mut pol = Proc::start(
        "mineloop-policy",
        &["--session", &session, "--connect", &endpoint],
    );

    assert!(
        sim.wait(Duration::from_secs(300)).success(),
        "simulator failed"
    );
    assert!(
        rec.wait(Duration::from_secs(30)).success(),
        "recorder failed"
    );
    assert!(pol.wait(Duration::from_secs(30)).success(), "policy failed");
    let sim_out = sim.stdout();
    assert!(
        sim_out.contains("RouteCompleted"),
        "simulator said: {sim_out}"
    );

    // Every expected channel is there with its schema.
    let info = mineloop_recorder::info(&log).expect("log readable");
    let expected = [
        ("/sim/clock", "mineloop.v1.Clock"),
        ("/sim/ego", "mineloop.v1.EgoState"),
        ("/sim/navigation", "mineloop.v1.NavigationCommand"),
        ("/sim/route", "mineloop.v1.Route"),
        ("/sim/bundle", "mineloop.v1.FrameBundle"),
        ("/sim/status", "mineloop.v1.EpisodeStatus"),
        ("/sim/events", "mineloop.v1.EpisodeEvent"),
        ("/sim/applied_control", "mineloop.v1.AppliedControl"),
        ("/sim/tf", "foxglove.FrameTransforms"),
        ("/sensor/lidar/lidar_top", "foxglove.PointCloud"),
        ("/policy/control", "mineloop.v1.Control"),
        ("/gt/scene", "foxglove.SceneUpdate"),
        ("/gt/agents", "mineloop.v1.AgentStates"),
        ("/gt/agents/scene", "foxglove.SceneUpdate"),
    ];
    for (topic, schema) in expected {
        let ch = info
            .channel(topic)
            .unwrap_or_else(|| panic!("{topic} missing: {info}"));
        assert_eq!(ch.schema.as_deref(), Some(schema), "{topic}");
        assert!(ch.messages > 0, "{topic} empty");
    }

    let msgs = mineloop_recorder::read_messages(&log).expect("messages");
    // The default scenario's oncoming traffic: every tick lists agents in
    // the reverse lane, moving, and the ego finished without touching one.
    let agent_ticks: Vec<AgentStates> = msgs
        .iter()
        .filter(|m| m.topic == "/gt/agents")
        .map(|m| decode(&m.data).expect("agents"))
        .collect();
    assert_eq!(
        agent_ticks.len(),
        info.channel("/sim/ego").expect("ego").messages as usize
    );
    let first = &agent_ticks[0];
    assert!(!first.agents.is_empty());
    assert!(
        first
            .agents
            .iter()
            .all(|a| a.lane == "reverse" && a.size.is_some())
    );
    // A quarter into the episode (by its end, the oncoming machines have
    // left the road, and none re-enters within sight of the ego).
    let moved = agent_ticks[agent_ticks.len() / 4]
        .agents
        .iter()
        .filter_map(|a| first.agents.iter().find(|b| b.id == a.id).map(|b| (a, b)))
        .any(|(a, b)| (a.lane_s - b.lane_s).abs() > 20.0);
    assert!(moved, "oncoming traffic drives");
    // Ticks strictly increase on the clock and the bundles; log time is sim time.
    let mut last: Option<u64> = None;
    let mut bundles = 0;
    for m in msgs.iter().filter(|m| m.topic == "/sim/clock") {
        let c: Clock = decode(&m.data).expect("clock");
        let tick = c.stamp.expect("stamp").tick;
        assert!(
            last.is_none_or(|l| tick == l + 1),
            "clock tick {tick} after {last:?}"
        );
        assert_eq!(
            m.log_time,
            (tick as f64 * c.dt * 1e9).round() as u64,
            "log time of tick {tick}"
        );
        last = Some(tick);
    }
    let mut last_bundle: Option<u64> = None;
    for m in msgs.iter().filter(|m| m.topic == "/sim/bundle") {
        let b: FrameBundle = decode(&m.data).expect("bundle");
        let tick = b.stamp.expect("stamp").tick;
        assert!(
            last_bundle.is_none_or(|l| tick > l),
            "bundle tick {tick} after {last_bundle:?}"
        );
        assert_eq!(b.captures.len(), 1, "one LiDAR sweep per bundle");
        last_bundle = Some(tick);
        bundles += 1;
    }
    assert!(bundles > 100, "only {bundles} bundles");

    // Each applied control is the one the policy sent for that tick.
    let sent: BTreeMap<u64, Control> = msgs
        .iter()
        .filter(|m| m.topic == "/policy/control")
        .map(|m| {
            let c: Control = decode(&m.data).expect("control");
            (c.tick, c)
        })
        .collect();
    let mut applied_ticks = BTreeSet::new();
    for m in msgs.iter().filter(|m| m.topic == "/sim/applied_control") {
        let a: AppliedControl = decode(&m.data).expect("applied");
        let tick = a.stamp.expect("stamp").tick;
        assert_eq!(a.status, "ok", "tick {tick}");
        let got = a.received.expect("received control");
        assert_eq!(Some(&got), sent.get(&tick), "tick {tick}");
        // The physics runs in f32: applied values are the received ones in f32.
        let f = |v: f64| v as f32 as f64;
        assert_eq!(a.steer, f(got.steer.clamp(-1.0, 1.0)));
        assert_eq!(a.throttle, f(got.throttle));
        assert_eq!(a.brake, f(got.brake));
        applied_ticks.insert(tick);
    }
    assert_eq!(
        applied_ticks.len(),
        sent.len(),
        "every control sent was applied"
    );

    // The last status says the route was completed.
    let st = mineloop_recorder::last_status(&log)
        .expect("read")
        .expect("status");
    assert_eq!(st.state, EpisodeState::Finished as i32);
    assert_eq!(st.termination, Termination::RouteCompleted as i32);
    assert!((st.route_completion - 1.0).abs() < 1e-9);
    // The policy's attachments carry sim time, so its controls are logged
    // at the time of the tick they answer.
    for m in msgs.iter().filter(|m| m.topic == "/policy/control") {
        let c: Control = decode(&m.data).expect("control");
        assert_eq!(
            m.log_time,
            c.tick * 100_000_000,
            "control of tick {}",
            c.tick
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
