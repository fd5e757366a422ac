//! `mineloop resim`: the logged scene and controls replayed in the
//! simulator reproduce the original run bit for bit up to the hand-over
//! tick, after which the new policy drives.

use std::time::Duration;

use mineloop_protocol::decode;
use mineloop_protocol::v1::{AppliedControl, EgoState};
use mineloop_recorder::LoggedMessage;
use mineloop_tests::{Proc, Run, unique_session};

fn by_tick<'a>(msgs: &'a [LoggedMessage], topic: &str) -> Vec<&'a LoggedMessage> {
    msgs.iter().filter(|m| m.topic == topic).collect()
}

#[test]
fn resim_from_a_tick_reproduces_the_log_up_to_that_tick() {
    let mut orig_run = Run::start(
        "resim-orig",
        &["--seed", "11", "--time-limit", "8", "--lidar-columns", "16"],
    );
    orig_run.finish(Duration::from_secs(120));
    let orig = orig_run.log.clone();
    let orig_s = orig.display().to_string();

    let copy = orig_run.scratch("resim.mcap");
    let copy_s = copy.display().to_string();
    let s2 = unique_session("resim-copy");
    let mut resim = Proc::start(
        "mineloop",
        &[
            "resim",
            &orig_s,
            "--from",
            "40",
            "--policy",
            "route-follower",
            "--session",
            &s2,
            "--record",
            &copy_s,
        ],
    );
    assert!(resim.wait(Duration::from_secs(120)).success());
    let report = resim.stdout();
    assert!(report.contains("(seed 11)"), "{report}");

    let a = mineloop_recorder::read_messages(&orig).expect("original");
    let b = mineloop_recorder::read_messages(&copy).expect("resim");
    // Ego states of ticks 0..=40 and LiDAR sweeps up to tick 40: identical bytes.
    for topic in ["/sim/ego", "/sensor/lidar/lidar_top"] {
        let (ea, eb) = (by_tick(&a, topic), by_tick(&b, topic));
        assert!(
            ea.len() > 40 && eb.len() > 40,
            "{topic}: {} and {}",
            ea.len(),
            eb.len()
        );
        for t in 0..=40 {
            assert_eq!(ea[t].data, eb[t].data, "{topic} differs at tick {t}");
        }
    }
    let e40: EgoState = decode(&by_tick(&b, "/sim/ego")[40].data).expect("ego");
    assert!(e40.speed > 1.0, "the truck was driving at the hand-over");
    // Who drove: the script before tick 40, the new policy from tick 40.
    for m in by_tick(&b, "/sim/applied_control") {
        let ac: AppliedControl = decode(&m.data).expect("applied");
        let tick = ac.stamp.expect("stamp").tick;
        let source = ac.received.expect("received").source;
        let want = if tick < 40 {
            "resim-script"
        } else {
            "scripted-then-route-follower"
        };
        assert_eq!(source, want, "tick {tick}");
    }
}

#[test]
fn resim_past_the_end_of_the_log_is_a_clear_error() {
    let mut run = Run::start("resim-short", &["--time-limit", "1", "--no-lidar"]);
    run.finish(Duration::from_secs(120));
    let orig_s = run.log.display().to_string();
    let out = std::process::Command::new(mineloop_tests::bin("mineloop"))
        .args(["resim", &orig_s, "--from", "500"])
        .output()
        .expect("run resim");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("tick 10") && err.contains("--from 500"),
        "{err}"
    );
}
