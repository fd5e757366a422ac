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
