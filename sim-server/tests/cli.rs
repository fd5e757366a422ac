//! `mineloop-sim` at the process boundary: bad input gets a clear error.

use std::process::Command;

fn sim(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_mineloop-sim"))
        .args(args)
        .output()
        .expect("run mineloop-sim");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn unknown_scenario_lists_the_builtins() {
    let (code, err) = sim(&["--scenario", "no-such-mine"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("no-such-mine") && err.contains("haul-road-short"),
        "{err}"
    );
}

#[test]
fn bad_scenario_file_names_file_and_field() {
    let path = std::env::temp_dir().join(format!("bad-scenario-{}.toml", std::process::id()));
    std::fs::write(&path, "name = 'x'\nseed = 'seven'\n").expect("write");
    let (code, err) = sim(&["--scenario", &path.display().to_string()]);
    assert_eq!(code, 1);
    assert!(
        err.contains(&path.display().to_string()) && err.contains("seed"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    let _ = std::fs::remove_file(path);
}

#[test]
fn bad_flags_are_named() {
    let (code, err) = sim(&["--wait-for", "boss"]);
    assert_eq!(code, 1);
    assert!(err.contains("--wait-for") && err.contains("boss"), "{err}");
    let (code, err) = sim(&["--session", "a/b"]);
    assert_eq!(code, 1);
    assert!(err.contains("a/b"), "{err}");
    let (code, err) = sim(&["--listen", "not-an-endpoint"]);
    assert_eq!(code, 1);
    assert!(err.contains("--listen"), "{err}");
    let (code, _) = sim(&["--mode", "sometimes"]);
    assert_eq!(code, 2, "clap rejects an unknown mode");
}
