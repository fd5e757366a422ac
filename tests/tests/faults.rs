//! Faults at the process boundary: a policy that stops answering, and
//! malformed or out-of-range controls sent to the simulator.

use std::time::{Duration, Instant};

use mineloop_protocol::v1::{
    AppliedControl, Control, EgoState, EpisodeEvent, EpisodeState, EpisodeStatus, EventKind,
    FrameBundle, Termination,
};
use mineloop_protocol::{Keys, Topic, decode, encode};
use mineloop_tests::{Proc, client, free_port, unique_session, wait_alive};
use zenoh::Wait;

struct Harness {
    sim: Proc,
    session: zenoh::Session,
    keys: Keys,
}

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

impl Harness {
    fn sub(&self, topic: Topic) -> Sub {
        self.session
            .declare_subscriber(self.keys.key(&topic))
            .wait()
            .expect("subscribe")
    }

    /// The control publisher, after announcing this client as the policy.
    fn policy(
        &self,
    ) -> (
        zenoh::pubsub::Publisher<'static>,
        zenoh::liveliness::LivelinessToken,
    ) {
        let control = self
            .session
            .declare_publisher(self.keys.key(&Topic::Control))
            .wait()
            .expect("publisher");
        let token = self
            .session
            .liveliness()
            .declare_token(self.keys.alive("policy"))
            .wait()
            .expect("token");
        (control, token)
    }
}

fn start(name: &str, extra: &[&str]) -> Harness {
    let sid = unique_session(name);
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut args = vec![
        "--session",
        sid.as_str(),
        "--listen",
        endpoint.as_str(),
        "--wait-for",
        "policy",
        "--no-lidar",
    ];
    args.extend_from_slice(extra);
    let sim = Proc::start("mineloop-sim", &args);
    let session = client(&endpoint);
    let keys = Keys::new(&sid).expect("session id");
    wait_alive(&session, &keys.alive("sim"), Duration::from_secs(30));
    Harness { sim, session, keys }
}

fn drain<T: prost::Message + Default + prost::Name>(sub: &Sub) -> Vec<T> {
    let mut out = Vec::new();
    while let Ok(Some(s)) = sub.try_recv() {
        out.push(decode::<T>(&s.payload().to_bytes()).expect("decodes"));
    }
    out
}

#[test]
fn a_policy_that_stops_answering_makes_the_truck_brake_to_a_stop() {
    let h = start(
        "timeout",
        &[
            "--control-timeout-ms",
            "100",
            "--max-consecutive-timeouts",
            "40",
        ],
    );
    let bundles = h.sub(Topic::Bundle);
    let events = h.sub(Topic::Events);
    let status = h.sub(Topic::Status);
    let ego = h.sub(Topic::Ego);
    let (control, _token) = h.policy();

    // Answer 60 ticks at full throttle, then go silent.
    let mut answered = 0;
    let deadline = Instant::now() + Duration::from_secs(60);
    while answered < 60 && Instant::now() < deadline {
        let Ok(Some(s)) = bundles.recv_timeout(Duration::from_millis(500)) else {
            continue;
        };
        let b: FrameBundle = decode(&s.payload().to_bytes()).expect("bundle");
        let tick = b.stamp.expect("stamp").tick;
        let c = Control {
            tick,
            throttle: 1.0,
            source: "test".into(),
            ..Default::default()
        };
        control.put(encode(&c)).wait().expect("put");
        answered += 1;
    }
    assert_eq!(answered, 60);

    let mut sim = h.sim;
    assert!(sim.wait(Duration::from_secs(60)).success());
    let evs: Vec<EpisodeEvent> = drain(&events);
    let timeouts: Vec<&EpisodeEvent> = evs
        .iter()
        .filter(|e| e.kind == EventKind::ControlTimeout as i32)
        .collect();
    assert!(!timeouts.is_empty(), "no timeout event in {evs:?}");
    assert_eq!(
        timeouts[0].stamp.expect("stamp").tick,
        60,
        "first unanswered tick"
    );
    let last: EpisodeStatus = drain(&status).pop().expect("status");
    assert_eq!(last.state, EpisodeState::Finished as i32);
    assert_eq!(last.termination, Termination::PolicyUnresponsive as i32);
    assert_eq!(last.control_timeouts, 40);
    let speeds: Vec<f64> = drain::<EgoState>(&ego).iter().map(|e| e.speed).collect();
    let top = speeds[..62].iter().cloned().fold(0.0, f64::max);
    assert!(
        top > 5.0,
        "the truck was moving before the policy went silent: {top}"
    );
    let end = *speeds.last().expect("ego states");
    assert!(end.abs() < 0.3, "braked to a stop: final speed {end}");
}

#[test]
fn malformed_and_out_of_range_controls_do_not_crash_the_simulator() {
    let h = start(
        "malformed",
        &["--control-timeout-ms", "300", "--time-limit", "4"],
    );
    let bundles = h.sub(Topic::Bundle);
    let events = h.sub(Topic::Events);
    let status = h.sub(Topic::Status);
    let applied = h.sub(Topic::AppliedControl);
    let (control, _token) = h.policy();

    let good = |tick| Control {
        tick,
        throttle: 0.5,
        source: "test".into(),
        ..Default::default()
    };
    let mut garbage_sent = 0u64;
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut ticks = 0u64;
    while Instant::now() < deadline && ticks < 40 {
        let Ok(Some(s)) = bundles.recv_timeout(Duration::from_millis(500)) else {
            if ticks > 0 { break } else { continue }
        };
        let b: FrameBundle = decode(&s.payload().to_bytes()).expect("bundle");
        let tick = b.stamp.expect("stamp").tick;
        ticks += 1;
        // Before each real answer: garbage, a truncated control, a NaN, and
        // a control for the wrong tick.
        let mut truncated = encode(&good(tick));
        truncated.truncate(truncated.len() - 2);
        let nan = Control {
            steer: f64::NAN,
            ..good(tick)
        };
        for bad in [vec![0xff, 0xff, 0xff, 0x07], truncated, encode(&nan)] {
            control.put(bad).wait().expect("put");
            garbage_sent += 1;
        }
        control.put(encode(&good(tick + 1000))).wait().expect("put");
        let answer = if tick == 5 {
            Control {
                steer: 7.0,
                throttle: 3.0,
                brake: -2.0,
                ..good(tick)
            }
        } else {
            good(tick)
        };
        control.put(encode(&answer)).wait().expect("put");
    }
    let mut sim = h.sim;
    assert!(
        sim.wait(Duration::from_secs(60)).success(),
        "simulator survived and ended normally"
    );
    let last: EpisodeStatus = drain(&status).pop().expect("status");
    assert_eq!(last.termination, Termination::Timeout as i32, "{last:?}");
    assert_eq!(
        last.controls_rejected, garbage_sent,
        "every malformed control counted"
    );
    assert_eq!(last.controls_clamped, 1);
    assert_eq!(
        last.controls_wrong_tick, ticks,
        "one wrong-tick control per tick"
    );
    assert_eq!(
        last.control_timeouts, 0,
        "the valid control of every tick was found"
    );
    let kinds: Vec<i32> = drain::<EpisodeEvent>(&events)
        .iter()
        .map(|e| e.kind)
        .collect();
    for k in [
        EventKind::ControlMalformed,
        EventKind::ControlWrongTick,
        EventKind::ControlClamped,
    ] {
        assert!(kinds.contains(&(k as i32)), "no {k:?} event");
    }
    let applied: Vec<AppliedControl> = drain(&applied);
    let a5 = applied
        .iter()
        .find(|a| a.stamp.is_some_and(|s| s.tick == 5))
        .expect("tick 5");
    assert_eq!(
        (a5.steer, a5.throttle, a5.brake, a5.status.as_str()),
        (1.0, 1.0, 0.0, "clamped")
    );
    assert!(applied.iter().all(|a| a.steer.is_finite()));
}
