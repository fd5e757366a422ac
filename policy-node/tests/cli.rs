//! `mineloop-policy` at the process boundary.

use std::process::Command;

#[test]
fn unknown_policy_lists_the_available_ones() {
    let out = Command::new(env!("CARGO_BIN_EXE_mineloop-policy"))
        .args(["--policy", "teleport"])
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        err.contains("teleport") && err.contains("route-follower"),
        "{err}"
    );
}

#[test]
fn gives_up_with_a_clear_message_when_no_simulator_answers() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port();
    let out = Command::new(env!("CARGO_BIN_EXE_mineloop-policy"))
        .args([
            "--session",
            "nobody-here",
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--startup-timeout",
            "1",
        ])
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("mineloop/nobody-here/sim/route"), "{err}");
}
