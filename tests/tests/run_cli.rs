//! `mineloop run` as a user types it: determinism across two runs, and
//! Ctrl-C in the middle of an episode still leaving a valid log.

use std::time::Duration;

use mineloop_protocol::decode;
use mineloop_protocol::v1::{EgoState, EpisodeState};
use mineloop_tests::{Proc, unique_session};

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
    let dir = std::env::temp_dir().join(unique_session("det"));
    let mut trajectories = Vec::new();
    for i in 0..2 {
        let log = dir.join(format!("run{i}.mcap"));
        let log_s = log.display().to_string();
        let session = unique_session(&format!("det{i}"));
        let mut run = Proc::start(
            "mineloop",
            &[
                "run",
                "--seed",
                "5",
                "--session",
                &session,
                "--record",
                &log_s,
                "--time-limit",
                "15",
                "--lidar-columns",
                "32",
            ],
        );
        assert!(
            run.wait(Duration::from_secs(240)).success(),
            "run {i} failed"
        );
        let out = run.stdout();
        assert!(out.contains("termination       timeout"), "run {i}: {out}");
        assert!(out.contains(&log_s), "report names the log: {out}");
        trajectories.push(ego_trajectory(&log));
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
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ctrl_c_mid_episode_leaves_a_valid_log() {
    let dir = std::env::temp_dir().join(unique_session("sigint"));
    let log = dir.join("run.mcap");
    let log_s = log.display().to_string();
    let session = unique_session("sigint");
    let mut run = Proc::start(
        "mineloop",
        &[
            "run",
            "--mode",
            "realtime",
            "--session",
            &session,
            "--record",
            &log_s,
            "--lidar-columns",
            "32",
        ],
    );
    // Real time keeps the episode going for about a minute of wall time;
    // let it get going, then interrupt it like a user would.
    let start = std::time::Instant::now();
    while start.elapsed() < Duration::from_secs(60) {
        if mineloop_recorder::info(&log).is_ok_and(|i| i.messages > 100) {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs(2));
    run.signal(libc::SIGINT);
    let status = run.wait(Duration::from_secs(60));
    assert!(status.success(), "mineloop run exit after Ctrl-C: {status}");
    let info = mineloop_recorder::info(&log).expect("valid log after Ctrl-C");
    assert!(
        info.from_summary,
        "log was finalized (has its summary): {info}"
    );
    assert!(info.incomplete.is_none(), "{info}");
    let st = mineloop_recorder::last_status(&log)
        .expect("read")
        .expect("status");
    assert_eq!(
        st.state,
        EpisodeState::Finished as i32,
        "final status recorded"
    );
    assert_eq!(
        st.termination,
        mineloop_protocol::v1::Termination::Interrupted as i32
    );
    let out = run.stdout();
    assert!(out.contains("interrupted"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}
