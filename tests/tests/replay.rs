//! `mineloop replay`: a recorded session re-published onto Zenoh under a new
//! session, recorded again, compared with the original.

use std::time::{Duration, Instant};

use mineloop_tests::{Proc, Run, free_port, unique_session};

fn record_original() -> Run {
    let mut run = Run::start("orig", &["--time-limit", "3", "--lidar-columns", "16"]);
    run.finish(Duration::from_secs(120));
    run
}

/// Replays `log` with `args` into a recorder on a fresh session; returns the
/// new log and the replay's wall time.
fn replay_into_recorder(
    dir: &std::path::Path,
    log: &std::path::Path,
    name: &str,
    args: &[&str],
) -> (std::path::PathBuf, f64) {
    let session = unique_session(name);
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let out = dir.join(format!("{name}.mcap"));
    let out_s = out.display().to_string();
    let log_s = log.display().to_string();
    let mut play_args = vec![
        "replay",
        log_s.as_str(),
        "--session",
        &session,
        "--listen",
        &endpoint,
        "--wait-for",
        "recorder",
    ];
    play_args.extend_from_slice(args);
    let mut play = Proc::start("mineloop", &play_args);
    let mut rec = Proc::start(
        "mineloop-recorder",
        &[
            "record",
            "--session",
            &session,
            "--out",
            &out_s,
            "--connect",
            &endpoint,
        ],
    );
    let t = Instant::now();
    assert!(
        play.wait(Duration::from_secs(120)).success(),
        "replay failed"
    );
    let wall = t.elapsed().as_secs_f64();
    // Let the last samples land, then stop the recorder.
    std::thread::sleep(Duration::from_millis(500));
    rec.signal(libc::SIGINT);
    assert!(rec.wait(Duration::from_secs(30)).success());
    (out, wall)
}

#[test]
fn replay_delivers_every_message_in_order_with_scaled_timing() {
    let original = record_original();
    let (dir, log) = (original.scratch(""), original.log.clone());
    let orig = mineloop_recorder::read_messages(&log).expect("original");
    let span = (orig.last().expect("msgs").log_time - orig[0].log_time) as f64 * 1e-9;
    assert!(span > 2.9, "3 s episode, span {span}");

    let (copy_log, wall) = replay_into_recorder(&dir, &log, "x2", &["--rate", "2"]);
    let copy = mineloop_recorder::read_messages(&copy_log).expect("copy");
    assert_eq!(copy.len(), orig.len(), "every message replayed");
    for (a, b) in orig.iter().zip(&copy) {
        assert_eq!(
            (&a.topic, a.log_time, &a.data),
            (&b.topic, b.log_time, &b.data)
        );
    }
    // At 2x, a 3 s log takes at least 1.5 s (and not wildly more).
    assert!(
        wall >= 0.9 * span / 2.0,
        "replay too fast: {wall} s for {span} s at 2x"
    );
    assert!(wall < span / 2.0 + 10.0, "replay too slow: {wall} s");

    // A topic filter and a start offset select what they say.
    let (part_log, _) = replay_into_recorder(
        &dir,
        &log,
        "part",
        &[
            "--rate",
            "inf",
            "--topics",
            "/sim/ego",
            "--start-offset",
            "1",
        ],
    );
    let part = mineloop_recorder::read_messages(&part_log).expect("part");
    let t0 = orig[0].log_time;
    let want: Vec<_> = orig
        .iter()
        .filter(|m| m.topic == "/sim/ego" && m.log_time >= t0 + 1_000_000_000)
        .collect();
    assert_eq!(part.len(), want.len());
    assert!(
        part.iter()
            .zip(want)
            .all(|(a, b)| a.data == b.data && a.topic == "/sim/ego")
    );
}

#[test]
fn a_log_cut_short_still_replays_its_complete_part() {
    let original = record_original();
    let (dir, log) = (original.scratch(""), original.log.clone());
    let bytes = std::fs::read(&log).expect("read");
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let (copy_log, _) = replay_into_recorder(&dir, &cut, "fromcut", &["--rate", "inf"]);
    let copy = mineloop_recorder::read_messages(&copy_log).expect("copy");
    let orig = mineloop_recorder::read_messages(&log).expect("orig");
    assert!(
        !copy.is_empty() && copy.len() < orig.len(),
        "{} of {}",
        copy.len(),
        orig.len()
    );
    assert!(
        copy.iter().zip(&orig).all(|(a, b)| a.data == b.data),
        "a prefix of the original"
    );
}

#[test]
fn mineloop_recover_turns_a_cut_log_into_a_complete_one() {
    let original = record_original();
    let (dir, log) = (original.scratch(""), original.log.clone());
    let bytes = std::fs::read(&log).expect("read");
    let cut = dir.join("crashed.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let fixed = dir.join("recovered.mcap");
    let (cut_s, fixed_s) = (cut.display().to_string(), fixed.display().to_string());
    let mut p = Proc::start("mineloop", &["recover", &cut_s, "-o", &fixed_s]);
    assert!(p.wait(Duration::from_secs(60)).success());
    let out = p.stdout();
    assert!(out.contains("the input was damaged"), "{out}");
    // Complete (strict reader, summary section) and a prefix of the original.
    let info = mineloop_recorder::info(&fixed).expect("info");
    assert!(info.from_summary && info.incomplete.is_none(), "{info}");
    let recovered = mineloop_recorder::read_messages(&fixed).expect("strict read");
    let orig = mineloop_recorder::read_messages(&log).expect("orig");
    assert!(!recovered.is_empty() && recovered.len() < orig.len());
    assert_eq!(recovered[..], orig[..recovered.len()]);
    assert!(
        out.contains(&format!("recovered {} messages", recovered.len())),
        "{out}"
    );
    // A file that is not a log: exit 1 with the file named, nothing written.
    let junk = dir.join("notes.txt");
    std::fs::write(&junk, "not a log").expect("write");
    let never = dir.join("never.mcap");
    let out = std::process::Command::new(mineloop_tests::bin("mineloop"))
        .args([
            "recover",
            &junk.display().to_string(),
            "-o",
            &never.display().to_string(),
        ])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("notes.txt") && err.contains("not an MCAP"),
        "{err}"
    );
    assert!(!never.exists());
}
