//! `mineloop` at the process boundary: bad arguments and launch files get
//! errors naming what is wrong.

use std::process::Command;

fn mineloop(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_mineloop"))
        .args(args)
        .output()
        .expect("run mineloop");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn help_lists_the_commands() {
    let (code, out, _) = mineloop(&["--help"]);
    assert_eq!(code, 0);
    assert!(out.contains("run") && out.contains("info"), "{out}");
}

#[test]
fn unknown_policy_and_scenario_are_named() {
    let (code, _, err) = mineloop(&["run", "--policy", "teleport"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("teleport") && err.contains("external"),
        "{err}"
    );
    let (code, _, err) = mineloop(&["run", "--scenario", "nowhere"]);
    assert_eq!(code, 1);
    assert!(err.contains("nowhere"), "{err}");
}

#[test]
fn bad_weather_is_refused_before_anything_starts() {
    let (code, _, err) = mineloop(&["run", "--weather", "smog:0.3"]);
    assert_eq!(code, 1);
    assert!(err.contains("--weather") && err.contains("smog"), "{err}");
    let (code, _, err) = mineloop(&["run", "--weather", "fog:1.5"]);
    assert_eq!(code, 1);
    assert!(err.contains("1.5"), "{err}");
}

#[test]
fn scenario_sweep_writes_runnable_variants_and_names_bad_values() {
    let dir = std::env::temp_dir().join(format!("sweep-{}", std::process::id()));
    let d = dir.display().to_string();
    let (code, out, err) = mineloop(&[
        "scenario",
        "sweep",
        "--weather",
        "clear,fog:0.7",
        "--density",
        "0,6",
        "--obstacle",
        "none,boulder",
        "--out",
        &d,
    ]);
    assert_eq!(code, 0, "{err}");
    let files: Vec<&str> = out.lines().collect();
    assert_eq!(files.len(), 8, "{out}");
    for f in &files {
        let text = std::fs::read_to_string(f).expect("written");
        assert!(text.contains("[weather]"), "{f}");
    }
    assert!(
        files
            .iter()
            .any(|f| f.ends_with("haul-road-short-fog70-d6-boulder.toml"))
    );
    let (code, _, err) = mineloop(&["scenario", "sweep", "--obstacle", "cow", "--out", &d]);
    assert_eq!(code, 1);
    assert!(err.contains("cow"), "{err}");
    let (code, out, _) = mineloop(&["scenario", "list"]);
    assert_eq!(code, 0);
    assert!(out.lines().any(|l| l == "haul-road-full-suite"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_launch_file_names_the_field() {
    let path = std::env::temp_dir().join(format!("bad-launch-{}.toml", std::process::id()));
    std::fs::write(
        &path,
        "[[node]]\nname = 'sim'\nexec = 'mineloop-sim'\nrole = 'sim'\nargs = ['{nope}']\n",
    )
    .expect("write");
    let (code, _, err) = mineloop(&["run", "--launch", &path.display().to_string(), "--no-lidar"]);
    assert_eq!(code, 1);
    assert!(err.contains("{nope}"), "{err}");
    std::fs::write(
        &path,
        "[[node]]\nname = 'sim'\nexec = 'mineloop-sim'\nrole = 'sim'\nretries = 3\n",
    )
    .expect("write");
    let (code, _, err) = mineloop(&["run", "--launch", &path.display().to_string()]);
    assert_eq!(code, 1);
    assert!(
        err.contains("retries") && err.contains(&path.display().to_string()),
        "{err}"
    );
    let _ = std::fs::remove_file(path);
}

#[test]
fn info_on_a_missing_log_names_it() {
    let (code, _, err) = mineloop(&["info", "/no/such/run.mcap"]);
    assert_eq!(code, 1);
    assert!(err.contains("/no/such/run.mcap"), "{err}");
}

#[test]
fn scene_render_writes_a_png_and_names_a_bad_scenario() {
    let out = std::env::temp_dir().join(format!("scene-{}.png", std::process::id()));
    let (code, stdout, err) = mineloop(&[
        "scene",
        "render",
        "--seed",
        "3",
        "--out",
        &out.display().to_string(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("seed 3"), "{stdout}");
    let bytes = std::fs::read(&out).expect("png written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "a PNG file");
    assert!(bytes.len() > 10_000, "an image, not an empty file");
    let _ = std::fs::remove_file(&out);
    let (code, _, err) = mineloop(&[
        "scene",
        "render",
        "--scenario",
        "atlantis",
        "--out",
        "/tmp/x.png",
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("atlantis"), "{err}");
}
