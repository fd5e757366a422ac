//! The load-haul-dump cycle as a user meets it (`haul-cycle`: bays at both
//! pads): the expert hauls from the shovel to the dump with the other
//! trucks loading, dumping and queueing around it, and scores 100; the
//! ground truth names the bays' legs and spots and says who is loading or
//! dumping.

use std::collections::BTreeSet;

use mineloop_protocol::v1;
use mineloop_tests::Run;

#[test]
fn the_expert_hauls_through_the_cycle_and_the_ground_truth_shows_loading_and_dumping() {
    let run = Run::expert_completes("cycle-expert", "haul-cycle");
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
