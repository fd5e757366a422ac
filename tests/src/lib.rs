//! Harness for tests that cross process boundaries: locating the real
//! binaries, unique sessions and ports, children with hard timeouts, and a
//! Zenoh client session on loopback.

pub mod python;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use mineloop_protocol::{ZenohArgs, zenoh_config};
use zenoh::Wait;

/// Directory holding the workspace's binaries (`target/<profile>`).
pub fn bin_dir() -> PathBuf {
    if let Ok(d) = std::env::var("MINELOOP_BIN_DIR") {
        return PathBuf::from(d);
    }
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-<hash>
    exe.parent()
        .and_then(|deps| deps.parent())
        .map(PathBuf::from)
        .expect("target dir")
}

/// Path of a MineLoop binary; panics with a hint when it is not built.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is not built; run the tests with `cargo nextest run --workspace` (or `cargo build --workspace` first)",
        p.display()
    );
    p
}

/// A session id no other test (or run) uses.
pub fn unique_session(name: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("t-{name}-{}-{nanos}", std::process::id())
}

/// A free loopback port to listen on
/// ([`mineloop_protocol::free_loopback_port`]).
pub fn free_port() -> u16 {
    mineloop_protocol::free_loopback_port().expect("a free loopback port")
}

/// A child process killed when dropped, so a failing test leaves nothing behind.
pub struct Proc {
    /// Name for messages.
    pub name: String,
    /// The child.
    pub child: Child,
}

impl Proc {
    /// Starts `bin` with `args`; stdout is captured, stderr inherited.
    pub fn start(name: &str, args: &[&str]) -> Proc {
        let child = Command::new(bin(name))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("start {name}: {e}"));
        Proc {
            name: name.to_string(),
            child,
        }
    }

    /// Waits for exit; kills the process and panics past `limit`.
    pub fn wait(&mut self, limit: Duration) -> ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().expect("try_wait") {
                return st;
            }
            if start.elapsed() > limit {
                let _ = self.child.kill();
                panic!("{} did not exit within {:?}", self.name, limit);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Sends a signal (e.g. `libc::SIGINT`).
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    /// Captured stdout (after exit).
    pub fn stdout(&mut self) -> String {
        use std::io::Read;
        let mut s = String::new();
        if let Some(out) = self.child.stdout.as_mut() {
            let _ = out.read_to_string(&mut s);
        }
        s
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A Zenoh peer session connected to `endpoint`, multicast off.
pub fn client(endpoint: &str) -> zenoh::Session {
    let args = ZenohArgs {
        connect: vec![endpoint.to_string()],
        ..Default::default()
    };
    let cfg = zenoh_config(&args, &["tcp/127.0.0.1:0"]).expect("config");
    zenoh::open(cfg).wait().expect("open zenoh")
}

/// Waits until `key`'s liveliness token is visible (panics after `limit`).
pub fn wait_alive(session: &zenoh::Session, key: &str, limit: Duration) {
    let start = Instant::now();
    while start.elapsed() < limit {
        let replies = session
            .liveliness()
            .get(key)
            .timeout(Duration::from_millis(200))
            .wait()
            .expect("liveliness get");
        while let Ok(r) = replies.recv() {
            if r.result().is_ok() {
                return;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("{key} not alive within {limit:?}");
}

/// Light LiDAR settings so process tests stay quick while still casting
/// real sweeps.
pub const LIGHT_LIDAR: &[&str] = &["--lidar-beams", "16", "--lidar-columns", "64"];

/// A `mineloop run` started by a test, on its own session and loopback
/// port, recording into a scratch directory that is removed on drop.
pub struct Run {
    /// The `mineloop` process.
    pub proc: Proc,
    /// Its session id.
    pub session: String,
    /// The endpoint its simulator listens on.
    pub endpoint: String,
    /// The log it records.
    pub log: PathBuf,
    dir: PathBuf,
}

impl Run {
    /// Starts `mineloop run --session S --listen E --record LOG` plus `extra`.
    pub fn start(name: &str, extra: &[&str]) -> Run {
        let session = unique_session(name);
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let dir = std::env::temp_dir().join(&session);
        let log = dir.join("run.mcap");
        let log_s = log.display().to_string();
        let mut args = vec![
            "run",
            "--session",
            session.as_str(),
            "--listen",
            endpoint.as_str(),
            "--record",
            log_s.as_str(),
        ];
        args.extend_from_slice(extra);
        let proc = Proc::start("mineloop", &args);
        Run {
            proc,
            session,
            endpoint,
            log,
            dir,
        }
    }

    /// Waits for `mineloop run` to exit successfully; returns its report.
    pub fn finish(&mut self, limit: Duration) -> String {
        let status = self.proc.wait(limit);
        let out = self.proc.stdout();
        assert!(status.success(), "mineloop run failed ({status}): {out}");
        out
    }

    /// Runs the privileged expert on `scenario` (without LiDAR), asserts
    /// that it completes the route with a driving score of 100, and returns
    /// the finished run (its log kept).
    pub fn expert_completes(name: &str, scenario: &str) -> Run {
        Run::expert_completes_with(name, scenario, &["--no-lidar"]).0
    }

    /// [`Run::expert_completes`] with these sensor arguments (`--no-lidar`,
    /// `--lidar-columns N`, ...); returns the run and its report.
    pub fn expert_completes_with(name: &str, scenario: &str, sensors: &[&str]) -> (Run, String) {
        let mut args = vec!["--scenario", scenario, "--policy", "expert"];
        args.extend_from_slice(sensors);
        let mut run = Run::start(name, &args);
        let report = run.finish(Duration::from_secs(300));
        assert!(
            report.contains("termination       route_completed"),
            "{report}"
        );
        let s = score_log(&run.log);
        assert_eq!(s["driving_score"].as_f64(), Some(100.0), "{s}");
        (run, report)
    }

    /// A path in the scratch directory.
    pub fn scratch(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The stdout of a finished command, after asserting that it succeeded
/// (the failure message shows both its stdout and stderr).
pub fn stdout_of_success(out: &std::process::Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// `mineloop score --json LOG`, parsed.
pub fn score_log(log: &Path) -> serde_json::Value {
    let out = Command::new(bin("mineloop"))
        .args(["score", "--json", &log.display().to_string()])
        .output()
        .expect("mineloop runs");
    serde_json::from_str(&stdout_of_success(&out)).expect("score JSON")
}

/// The kinds of a score's infractions (`collision-static`, ...), in order.
pub fn infraction_kinds(score: &serde_json::Value) -> Vec<String> {
    score["infractions"]
        .as_array()
        .map(|v| {
            v.iter()
                .filter_map(|i| i["kind"].as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}
