//! `mineloop run` as a user types it: determinism across two runs, and
//! Ctrl-C in the middle of an episode still leaving a valid log.

use std::time::Duration;

use mineloop_protocol::decode;
use mineloop_protocol::v1::{EgoState, EpisodeState, Termination};
use mineloop_tests::Run;

fn ego_trajectory(log: &std::path::Path) -> Vec<EgoState> {
    mineloop_recorder::read_messages(log)
        .expect("log")
        .iter()
        .filter(|m| m.topic == "/sim/ego")
        .map(|m| decode::<EgoState>(&m.data).expect("ego"))
        .collect()
}

#[test]
fn two_lockstep_runs_with_one_seed_give_identical_trajectories() {
    let mut trajectories = Vec::new();
    for i in 0..2 {
        let mut run = Run::start(
            &format!("det{i}"),
            &["--seed", "5", "--time-limit", "15", "--lidar-columns", "32"],
        );
        let out = run.finish(Duration::from_secs(240));
        assert!(out.contains("termination       timeout"), "run {i}: {out}");
        assert!(
            out.contains(&run.log.display().to_string()),
            "report names the log: {out}"
        );
        trajectories.push(ego_trajectory(&run.log));
    }
    assert_eq!(trajectories[0].len(), 150, "15 s at 10 Hz");
    let moved = trajectories[0]
        .last()
        .and_then(|e| e.pose)
        .and_then(|p| p.position)
        .expect("pose");
    let start = trajectories[0][0]
        .pose
        .and_then(|p| p.position)
        .expect("pose");
    assert!(
        (moved.x - start.x).hypot(moved.y - start.y) > 30.0,
        "the truck drove"
    );
    // Exact equality: same seed and policy give bit-identical states.
    assert!(
        trajectories[0] == trajectories[1],
        "ego trajectories differ"
    );
}

#[test]
fn ctrl_c_mid_episode_leaves_a_valid_log() {
    // Real time keeps the episode going for about a minute of wall time.
    let mut run = Run::start("sigint", &["--mode", "realtime", "--lidar-columns", "32"]);
    // Let it get going, then interrupt it like a user would.
    let start = std::time::Instant::now();
    while start.elapsed() < Duration::from_secs(60) {
        if mineloop_recorder::info(&run.log).is_ok_and(|i| i.messages > 100) {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs(2));
    run.proc.signal(libc::SIGINT);
    let out = run.finish(Duration::from_secs(60));
    assert!(out.contains("interrupted"), "{out}");
    let info = mineloop_recorder::info(&run.log).expect("valid log after Ctrl-C");
    assert!(
        info.from_summary,
        "log was finalized (has its summary): {info}"
    );
    assert!(info.incomplete.is_none(), "{info}");
    let st = mineloop_recorder::last_status(&run.log)
        .expect("read")
        .expect("status");
    assert_eq!(
        st.state,
        EpisodeState::Finished as i32,
        "final status recorded"
    );
    assert_eq!(st.termination, Termination::Interrupted as i32);
}
