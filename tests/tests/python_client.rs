//! The Python client (python/): an external Python policy drives a route
//! end to end, and the gymnasium wrapper passes gymnasium's env checker.

use std::process::Command;
use std::time::Duration;

use mineloop_tests::python::{python, repo_root};
use mineloop_tests::{Proc, bin_dir, free_port, unique_session};

#[test]
fn a_python_policy_drives_the_default_route_to_its_end() {
    let py = python();
    let session = unique_session("py");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let dir = std::env::temp_dir().join(&session);
    let log = dir.join("run.mcap");
    let log_s = log.display().to_string();
    let mut run = Proc::start(
        "mineloop",
        &[
            "run",
            "--policy",
            "external",
            "--session",
            &session,
            "--listen",
            &endpoint,
            "--record",
            &log_s,
            "--no-lidar",
        ],
    );
    let out = Command::new(py)
        .arg(repo_root().join("python/examples/route_follower.py"))
        .args(["--session", &session, "--endpoint", &endpoint])
        .output()
        .expect("run the python example");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python policy: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("ROUTE_COMPLETED"), "{stdout}");
    assert!(run.wait(Duration::from_secs(120)).success());
    let report = run.stdout();
    assert!(
        report.contains("termination       route_completed"),
        "{report}"
    );
    let st = mineloop_recorder::last_status(&log)
        .expect("log")
        .expect("status");
    assert_eq!(st.controls_rejected + st.control_timeouts, 0, "{st:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_gymnasium_env_passes_gymnasiums_checker() {
    let py = python();
    let out = Command::new(py)
        .arg(repo_root().join("python/tests/check_env.py"))
        .env("MINELOOP_BIN_DIR", bin_dir())
        .env("RUST_LOG", "warn")
        .output()
        .expect("run check_env.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "check_env.py: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("check_env passed"), "{stdout}");
}
