//! The Python client (python/): an external Python policy drives a route
//! end to end, and the gymnasium wrapper passes gymnasium's env checker.

use std::process::Command;
use std::time::Duration;

use mineloop_tests::python::{python, repo_root};
use mineloop_tests::{Run, bin_dir};

fn run_python(script: &str, args: &[&str]) -> String {
    let out = Command::new(python())
        .arg(repo_root().join(script))
        .args(args)
        .env("MINELOOP_BIN_DIR", bin_dir())
        .env("RUST_LOG", "warn")
        .output()
        .unwrap_or_else(|e| panic!("run {script}: {e}"));
    mineloop_tests::stdout_of_success(&out)
}

#[test]
fn a_python_policy_drives_the_default_route_to_its_end() {
    let mut run = Run::start("py", &["--policy", "external", "--no-lidar"]);
    let stdout = run_python(
        "python/examples/route_follower.py",
        &["--session", &run.session, "--endpoint", &run.endpoint],
    );
    assert!(stdout.contains("ROUTE_COMPLETED"), "{stdout}");
    let report = run.finish(Duration::from_secs(120));
    assert!(
        report.contains("termination       route_completed"),
        "{report}"
    );
    let st = mineloop_recorder::last_status(&run.log)
        .expect("log")
        .expect("status");
    assert_eq!(st.controls_rejected + st.control_timeouts, 0, "{st:?}");
}

#[test]
fn the_gymnasium_env_passes_gymnasiums_checker() {
    let stdout = run_python("python/tests/check_env.py", &[]);
    assert!(stdout.contains("check_env passed"), "{stdout}");
}

#[test]
fn the_official_mcap_reader_decodes_every_message_from_the_schemas_in_the_log() {
    let mut run = Run::start(
        "mcapcheck",
        &["--time-limit", "3", "--lidar-columns", "16", "--occupancy"],
    );
    run.finish(Duration::from_secs(120));
    let stdout = run_python(
        "python/tests/check_mcap.py",
        &[&run.log.display().to_string()],
    );
    assert!(stdout.contains("on 16 channels"), "{stdout}");
    assert!(stdout.contains("foxglove.VoxelGrid"), "{stdout}");
}
