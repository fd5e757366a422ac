//! The load-haul-dump cycle as a user meets it (`haul-cycle`: bays at both
//! pads): the expert hauls from the shovel to the dump with the other
//! trucks loading, dumping and queueing around it, and scores 100; the
//! ground truth names the bays' legs and spots and says who is loading or
//! dumping; with a wheel loader at the face, the loader works its V.

use std::collections::BTreeSet;

use mineloop_protocol::v1;
use mineloop_tests::Run;

#[test]
fn the_expert_hauls_through_the_cycle_and_the_ground_truth_shows_loading_and_dumping() {
    let run = Run::expert_completes("cycle-expert", "haul-cycle");
    cycle_ran(&run);
}

/// The haul cycle exported as a map (`mineloop scene export`): its
/// scenario on the map runs the same cycle, the face shovel standing on the
/// map as a machine, and the expert scores 100 there too.
#[test]
fn the_haul_cycle_exported_as_a_map_runs_its_cycle_on_the_map() {
    let dir = std::env::temp_dir().join(mineloop_tests::unique_session("cycle-map"));
    let out = std::process::Command::new(mineloop_tests::bin("mineloop"))
        .args(["scene", "export", "--scenario", "haul-cycle", "--out"])
        .arg(&dir)
        .output()
        .expect("mineloop runs");
    mineloop_tests::stdout_of_success(&out);
    let scenario = dir.join("scenario.toml").display().to_string();
    let run = Run::expert_completes("cycle-map-expert", &scenario);
    cycle_ran(&run);
    let messages = mineloop_recorder::read_messages(&run.log).expect("log");
    let shovel = messages
        .iter()
        .filter(|m| m.topic == "/gt/agents")
        .any(|m| {
            let a: v1::AgentStates = mineloop_protocol::decode(&m.data).expect("agents");
            a.agents
                .iter()
                .any(|a| a.kind() == v1::AgentKind::Excavator)
        });
    assert!(shovel, "no face shovel in the ground truth");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The run's ground truth shows a truck loading at the spot (empty,
/// standing), one dumping (loaded) and the dumping bay's three legs.
fn cycle_ran(run: &Run) {
    let messages = mineloop_recorder::read_messages(&run.log).expect("log");
    let mut places = BTreeSet::new();
    let (mut loading, mut dumping) = (false, false);
    for m in messages.iter().filter(|m| m.topic == "/gt/agents") {
        let a: v1::AgentStates = mineloop_protocol::decode(&m.data).expect("agents");
        for a in &a.agents {
            places.insert(a.lane.clone());
            match a.activity() {
                v1::AgentActivity::Loading => {
                    assert_eq!(a.lane, "loading-spot", "{a:?}");
                    assert!(!a.loaded && a.speed == 0.0, "empty, standing: {a:?}");
                    loading = true;
                }
                v1::AgentActivity::Dumping => {
                    assert_eq!(a.lane, "dumping-spot", "{a:?}");
                    assert!(a.loaded, "tips a load: {a:?}");
                    dumping = true;
                }
                _ => {}
            }
        }
    }
    assert!(
        loading && dumping,
        "loading {loading}, dumping {dumping}: {places:?}"
    );
    for leg in ["dumping-approach", "dumping-reverse", "dumping-exit"] {
        assert!(places.contains(leg), "{leg} not in {places:?}");
    }
}

#[test]
fn the_expert_climbs_out_of_the_open_pit_on_its_spiral_ramp() {
    // `open-pit`: loaded from the shovel on the pit floor, 80 m up the
    // benched walls at 9 %, over the rim to the dump, among the cycle's
    // trucks.
    let run = Run::expert_completes("pit-expert", "open-pit");
    let messages = mineloop_recorder::read_messages(&run.log).expect("log");
    let (mut low, mut high, mut turned, mut last_yaw) = (f64::MAX, f64::MIN, 0.0, None);
    for m in messages.iter().filter(|m| m.topic == "/sim/ego") {
        let e: v1::EgoState = mineloop_protocol::decode(&m.data).expect("ego");
        let z = e
            .pose
            .as_ref()
            .and_then(|p| p.position.as_ref())
            .expect("pose")
            .z;
        (low, high) = (low.min(z), high.max(z));
        if let Some(y) = last_yaw {
            let d: f64 = e.yaw - y;
            turned +=
                (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        }
        last_yaw = Some(e.yaw);
    }
    assert!(high - low > 78.0, "climbed from {low:.1} m to {high:.1} m");
    assert!(
        turned.abs() > 1.5 * std::f64::consts::PI,
        "turned {:.0} degrees on the way up",
        turned.to_degrees()
    );
}

#[test]
fn with_a_wheel_loader_at_the_face_the_ground_truth_shows_it_carrying_buckets_to_the_truck() {
    // `haul-cycle-wheel-loader`: no shovel; the loader works its V between
    // the face and the truck at the loading spot while the expert hauls.
    let run = Run::expert_completes("loader-expert", "haul-cycle-wheel-loader");
    let messages = mineloop_recorder::read_messages(&run.log).expect("log");
    let mut places = BTreeSet::new();
    let (mut fastest, mut carried, mut loading) = (0.0f64, false, false);
    let mut loader_ids = BTreeSet::new();
    for m in messages.iter().filter(|m| m.topic == "/gt/agents") {
        let a: v1::AgentStates = mineloop_protocol::decode(&m.data).expect("agents");
        for a in &a.agents {
            assert_ne!(a.kind(), v1::AgentKind::Excavator, "no shovel: {a:?}");
            if a.activity() == v1::AgentActivity::Loading {
                assert_eq!(a.lane, "loading-spot", "{a:?}");
                loading = true;
            }
            if a.kind() != v1::AgentKind::WheelLoader {
                continue;
            }
            loader_ids.insert(a.id);
            places.insert(a.lane.clone());
            assert!(
                matches!(
                    a.activity(),
                    v1::AgentActivity::Working | v1::AgentActivity::Stopped
                ),
                "{a:?}"
            );
            assert!(
                !mineloop_protocol::is_static_agent(a),
                "a working loader drives"
            );
            fastest = fastest.max(a.speed);
            // A full bucket on its way to the truck.
            carried |= a.loaded && a.lane == "loader-to-truck" && a.speed > 0.5;
        }
    }
    assert_eq!(loader_ids.len(), 1, "{loader_ids:?}");
    assert!(loading, "a truck stands at the loading spot");
    assert!(carried, "the loader carried a full bucket to the truck");
    assert!(fastest > 1.5, "its top speed {fastest:.2} m/s");
    for p in ["loader-to-face", "loader-to-truck"] {
        assert!(places.contains(p), "{p} not in {places:?}");
    }
}
