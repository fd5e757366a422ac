//! `mineloop bench` as a user runs it: real coordinator, real worker
//! processes, real episodes with the privileged expert. A worker is killed
//! in the middle of a route, and every route is still scored exactly once;
//! running the same command again resumes from the journal and runs
//! nothing.

use std::collections::HashSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use mineloop_tests::{bin, unique_session};

/// A light copy of the default scenario (small LiDAR), so the debug build
/// runs the routes quickly; the routes' own settings go on top of it.
fn light_base(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-server/scenarios/haul-road-short.toml"),
    )
    .expect("scenario");
    let text = text
        .replace("beams = 128", "beams = 16")
        .replace("columns = 256", "columns = 64");
    let p = dir.join("light.toml");
    std::fs::write(&p, text).expect("write scenario");
    p
}

fn routes_file(dir: &Path) -> PathBuf {
    let base = light_base(dir);
    let mut text = String::from("version = \"test-routes\"\n");
    for (i, (task, obstacle)) in [
        ("haul-road", "none"),
        ("obstacle-boulder", "boulder"),
        ("haul-road", "none"),
        ("obstacle-boulder", "boulder"),
    ]
    .iter()
    .enumerate()
    {
        text.push_str(&format!(
            r#"
[[route]]
id = "r{i}-{task}"
split = "test"
task = "{task}"
base = "{}"
seed = {}
weather = "{}"
length_m = 200.0
oncoming_per_km = 3.0
same_direction_per_km = 0.0
obstacle = "{obstacle}"
obstacle_at = 0.6
time_limit_s = 90.0
"#,
            base.display(),
            40 + i,
            if i % 2 == 0 { "clear" } else { "dust:0.5" },
        ));
    }
    let p = dir.join("routes.toml");
    std::fs::write(&p, text).expect("write routes");
    p
}

/// A unique name, a scratch directory and the light routes file in it.
fn scratch(what: &str) -> (String, PathBuf, PathBuf) {
    let name = unique_session(what);
    let dir = std::env::temp_dir().join(&name);
    std::fs::create_dir_all(&dir).expect("dir");
    let routes = routes_file(&dir);
    (name, dir, routes)
}

/// Processes whose command line mentions `needle` (besides this test).
fn processes_with(needle: &str) -> Vec<String> {
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        if let Ok(cmd) = std::fs::read(e.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) && !cmd.contains("nextest") {
                found.push(cmd);
            }
        }
    }
    found
}

fn journal_ids(out: &Path) -> Vec<String> {
    std::fs::read_to_string(out.join("journal.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("journal line is JSON");
            v["id"].as_str().expect("id").to_string()
        })
        .collect()
}

#[test]
fn a_worker_killed_mid_route_loses_nothing_and_the_rerun_resumes() {
    let (name, dir, routes) = scratch("bench");
    let out = dir.join("out");
    let bench_id = format!("b{}", &name.replace(['-', '_'], "")[..]);
    let bench_id = &bench_id[..bench_id.len().min(40)];
    let args = |out: &Path, policy: &str| -> Vec<String> {
        [
            "bench",
            "--policy",
            policy,
            "--split",
            "test",
            "--workers",
            "2",
            "--no-progress",
            "--keep-logs",
            "all",
            "--bench-id",
            bench_id,
            "--routes",
            &routes.display().to_string(),
            "--out",
            &out.display().to_string(),
        ]
        .map(String::from)
        .to_vec()
    };
    let mut child = Command::new(bin("mineloop"))
        .args(args(&out, "expert"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start mineloop bench");
    // Worker pids from the coordinator's messages.
    let (tx, rx) = mpsc::channel::<String>();
    let stderr = child.stderr.take().expect("stderr");
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("[bench] {line}");
            let _ = tx.send(line);
        }
    });
    let start = Instant::now();
    let limit = Duration::from_secs(420);
    let mut w1_pid: Option<i32> = None;
    let mut killed = false;
    let mut lines = Vec::new();
    loop {
        while let Ok(l) = rx.try_recv() {
            if let Some(rest) = l.strip_prefix("mineloop bench: worker w1 started (pid ")
                && let Some(pid) = rest.split(')').next()
            {
                w1_pid = pid.parse().ok();
            }
            lines.push(l);
        }
        // Kill worker w1 once both workers are in their first route (their
        // logs exist) and none has finished yet.
        if !killed && let Some(pid) = w1_pid {
            let logs = std::fs::read_dir(out.join("logs"))
                .map(|d| d.count())
                .unwrap_or(0);
            if logs >= 2 && journal_ids(&out).is_empty() {
                std::thread::sleep(Duration::from_millis(500));
                // SAFETY: kill(2) on a pid our child reported.
                unsafe {
                    libc::kill(pid, libc::SIGKILL);
                }
                killed = true;
            }
        }
        if let Some(status) = child.try_wait().expect("try_wait") {
            assert!(
                status.success(),
                "mineloop bench failed: {status}\n{}",
                lines.join("\n")
            );
            break;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!(
                "mineloop bench did not finish in {limit:?}\n{}",
                lines.join("\n")
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(killed, "worker w1 was killed mid-route");
    let mut stdout = String::new();
    use std::io::Read;
    child
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut stdout)
        .expect("read stdout");
    assert!(stdout.contains("driving score"), "{stdout}");

    // Every route exactly once, in the journal and in the results.
    let ids = journal_ids(&out);
    assert_eq!(ids.len(), 4, "{ids:?}");
    assert_eq!(ids.iter().collect::<HashSet<_>>().len(), 4, "{ids:?}");
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).expect("results.json"))
            .expect("results JSON");
    let routes_v = results["routes"].as_array().expect("routes");
    assert_eq!(routes_v.len(), 4);
    assert!(
        results["reassigned"].as_u64().expect("reassigned") >= 1,
        "the killed worker's route was reassigned: {}",
        results["reassigned"]
    );
    for r in routes_v {
        let ds = r["driving_score"].as_f64().expect("driving_score");
        assert!((0.0..=100.0).contains(&ds), "{r}");
        assert!(r["error"].is_null(), "route could not be run: {r}");
        let log = PathBuf::from(r["log"].as_str().expect("log"));
        assert!(log.exists(), "{}", log.display());
        // The score in the results is the score of the log.
        let score = Command::new(bin("mineloop"))
            .args(["score", "--json"])
            .arg(&log)
            .output()
            .expect("mineloop score");
        assert!(score.status.success());
        let again: serde_json::Value = serde_json::from_slice(&score.stdout).expect("score JSON");
        assert_eq!(again, r["score"], "{}", log.display());
    }
    // The expert drives these short clean routes to completion.
    let mean = results["totals"]["driving_score"].as_f64().expect("total");
    assert!(mean > 80.0, "expert mean driving score {mean}");
    for f in ["report.md", "plots/score_by_task_weather.png"] {
        assert!(out.join(f).exists(), "{f}");
    }
    let report = std::fs::read_to_string(out.join("report.md")).expect("report");
    assert!(report.contains("| obstacle-boulder |"), "{report}");
    // The killed worker's simulator, policy and recorder did not outlive it.
    let t = Instant::now();
    while !processes_with(bench_id).is_empty() && t.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        processes_with(bench_id).is_empty(),
        "left behind: {:?}",
        processes_with(bench_id)
    );

    // The same command again resumes: nothing is run, nothing duplicated.
    let logs_before = std::fs::read_dir(out.join("logs")).expect("logs").count();
    let again = Command::new(bin("mineloop"))
        .args(args(&out, "expert"))
        .output()
        .expect("rerun");
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert!(
        String::from_utf8_lossy(&again.stdout).contains("4 resumed"),
        "{}",
        String::from_utf8_lossy(&again.stdout)
    );
    assert_eq!(journal_ids(&out).len(), 4);
    assert_eq!(
        std::fs::read_dir(out.join("logs")).expect("logs").count(),
        logs_before
    );
    // Another policy into the same directory is refused, naming both.
    let other = Command::new(bin("mineloop"))
        .args(args(&out, "route-follower"))
        .output()
        .expect("other policy");
    assert!(!other.status.success());
    let err = String::from_utf8_lossy(&other.stderr);
    assert!(
        err.contains("expert") && err.contains("route-follower"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_list_prints_one_route_id_a_line() {
    let out = Command::new(bin("mineloop"))
        .args(["bench", "--list", "--split", "test"])
        .output()
        .expect("mineloop bench --list");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    let ids: Vec<&str> = text.lines().collect();
    assert!(ids.len() >= 40, "{} test routes", ids.len());
    assert!(
        ids.iter()
            .all(|l| l.starts_with("test-") && !l.contains(' '))
    );
    assert_eq!(ids.iter().collect::<HashSet<_>>().len(), ids.len());
    let bad = Command::new(bin("mineloop"))
        .args(["bench", "--list", "--split", "dev"])
        .output()
        .expect("bad split");
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--split dev"));
}

#[test]
fn collect_records_every_scene_with_occupancy_on_its_keyframes() {
    let (_, dir, routes) = scratch("collect");
    let out = dir.join("data");
    let mineloop = |args: &[&str]| {
        Command::new(bin("mineloop"))
            .args(args)
            .args(["--split", "test", "--no-progress", "--routes"])
            .arg(&routes)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("mineloop")
    };
    let run = mineloop(&["collect", "--scenes", "2"]);
    assert!(
        run.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("collection.json")).expect("summary"))
            .expect("JSON");
    let scenes = summary["scenes"].as_array().expect("scenes");
    assert_eq!(scenes.len(), 2);
    let mut keyframes = 0;
    for s in scenes {
        let log = PathBuf::from(s["log"].as_str().expect("log"));
        let msgs = mineloop_recorder::read_messages(&log).expect("a complete log");
        let count = |topic: &str| msgs.iter().filter(|m| m.topic == topic).count() as u64;
        assert_eq!(count("/sim/ego"), s["frames"].as_u64().expect("frames"));
        assert_eq!(
            count("/gt/occupancy"),
            s["keyframes"].as_u64().expect("keyframes")
        );
        keyframes += count("/gt/occupancy");
    }
    assert_eq!(summary["keyframes"].as_u64(), Some(keyframes));
    // A benchmark into the same directory is refused.
    let bench = mineloop(&["bench", "--policy", "expert"]);
    assert!(!bench.status.success());
    assert!(String::from_utf8_lossy(&bench.stderr).contains("collection"));
    let _ = std::fs::remove_dir_all(&dir);
}
