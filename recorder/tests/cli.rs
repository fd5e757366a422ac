//! End-to-end tests of the `mineloop-recorder` binary.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use mineloop_protocol::v1::{EgoState, EpisodeState, EpisodeStatus};
use mineloop_protocol::{Attachment, Keys, Topic, ZenohArgs, encode, zenoh_config};
use zenoh::Wait;

const BIN: &str = env!("CARGO_BIN_EXE_mineloop-recorder");

/// A fresh directory under the system temp dir, unique per test.
fn temp_dir(tag: &str) -> PathBuf {
    static N: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let dir = std::env::temp_dir().join(format!(
        "mineloop-recorder-cli-{tag}-{}-{}-{nanos}",
        std::process::id(),
        N.fetch_add(1, Ordering::SeqCst)
    ));
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

fn unique_session(tag: &str) -> String {
    format!("cli-{tag}-{}", std::process::id())
}

fn free_port() -> u16 {
    mineloop_protocol::free_loopback_port().expect("a free loopback port")
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("run recorder")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Kills the child if a test fails before it exited.
struct Recorder {
    child: Child,
    stderr_path: PathBuf,
}

impl Recorder {
    fn spawn(dir: &Path, args: &[&str]) -> Self {
        let stderr_path = dir.join("recorder.stderr");
        let err = File::create(&stderr_path).expect("stderr file");
        let child = Command::new(BIN)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(err)
            .spawn()
            .expect("spawn recorder");
        Self { child, stderr_path }
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    /// Sends `sig` to the child (not yet reaped, so the pid is still ours).
    fn signal(&self, sig: libc::c_int) {
        let pid = libc::pid_t::try_from(self.child.id()).expect("pid fits");
        // SAFETY: kill(2) on our own child's pid has no memory effects.
        let rc = unsafe { libc::kill(pid, sig) };
        assert_eq!(rc, 0, "kill({sig}) failed");
    }

    /// Waits for exit, failing (after killing it) past `limit`; returns the
    /// status and stdout.
    fn wait(&mut self, limit: Duration) -> (ExitStatus, String) {
        let deadline = Instant::now() + limit;
        loop {
            match self.child.try_wait().expect("try_wait") {
                Some(status) => {
                    let mut out = String::new();
                    if let Some(mut s) = self.child.stdout.take() {
                        std::io::Read::read_to_string(&mut s, &mut out).expect("stdout");
                    }
                    return (status, out);
                }
                None if Instant::now() > deadline => {
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    panic!(
                        "recorder did not exit within {limit:?}; stderr:\n{}",
                        self.stderr()
                    );
                }
                None => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A Zenoh session of the test, connected to the recorder's port.
fn test_session(port: u16) -> zenoh::Session {
    let args = ZenohArgs {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        listen: vec!["tcp/127.0.0.1:0".into()],
        zenoh_config: None,
    };
    let config = zenoh_config(&args, &[]).expect("config");
    zenoh::open(config).wait().expect("open test session")
}

/// Polls for the recorder's liveliness token for up to 10 s.
fn wait_for_recorder(session: &zenoh::Session, keys: &Keys, rec: &Recorder) {
    let token = keys.alive("recorder");
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        let replies = session
            .liveliness()
            .get(&token)
            .timeout(Duration::from_millis(500))
            .wait()
            .expect("liveliness get");
        while let Ok(reply) = replies.recv() {
            if reply.result().is_ok() {
                return;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!(
        "recorder token {token} not visible within 10 s; stderr:\n{}",
        rec.stderr()
    );
}

fn put(session: &zenoh::Session, key: &str, payload: Vec<u8>, tick: u64, sim_time_ns: u64) {
    session
        .put(key, payload)
        .attachment(Attachment { tick, sim_time_ns }.to_bytes().to_vec())
        .wait()
        .expect("put");
}

#[test]
fn info_on_missing_file_fails_naming_it() {
    let path = temp_dir("missing").join("nope.mcap");
    let path = path.to_str().expect("utf-8 path");
    let o = run(&["info", path]);
    assert_eq!(o.status.code(), Some(1), "{o:?}");
    assert!(stderr(&o).contains(path), "{}", stderr(&o));
}

#[test]
fn info_on_garbage_fails_cleanly() {
    let path = temp_dir("garbage").join("garbage.mcap");
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15 ^ u64::from(std::process::id());
    let bytes: Vec<u8> = (0..4096)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect();
    std::fs::write(&path, bytes).expect("write garbage");
    let o = run(&["info", path.to_str().expect("utf-8 path")]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{o:?}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains("not an MCAP file"), "{err}");
    assert!(err.contains(&path.display().to_string()), "{err}");
}

#[test]
fn bad_session_id_fails_naming_it() {
    let out = temp_dir("badsession").join("x.mcap");
    let o = run(&[
        "record",
        "--session",
        "bad/session",
        "--out",
        out.to_str().expect("utf-8 path"),
        "--max-duration",
        "1",
    ]);
    assert_eq!(o.status.code(), Some(1), "{o:?}");
    assert!(stderr(&o).contains("bad/session"), "{}", stderr(&o));
    assert!(!out.exists(), "no file for a refused session");
}

#[test]
fn bad_arguments_exit_with_2() {
    for args in [
        &["record", "--out", "x.mcap"][..],
        &[
            "record",
            "--session",
            "s",
            "--out",
            "x.mcap",
            "--max-duration",
            "-1",
        ],
        &[
            "record",
            "--session",
            "s",
            "--out",
            "x.mcap",
            "--max-duration",
            "soon",
        ],
        &["frobnicate"],
    ] {
        let o = run(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {o:?}");
    }
}

#[test]
fn max_duration_stops_and_leaves_a_valid_empty_file() {
    let dir = temp_dir("maxdur");
    let out = dir.join("a/b/empty.mcap");
    let session = unique_session("maxdur");
    let start = Instant::now();
    let mut rec = Recorder::spawn(
        &dir,
        &[
            "record",
            "--session",
            &session,
            "--out",
            out.to_str().expect("utf-8 path"),
            "--max-duration",
            "0.5",
        ],
    );
    let (status, stdout) = rec.wait(Duration::from_secs(15));
    assert!(status.success(), "{status:?}; stderr:\n{}", rec.stderr());
    assert!(start.elapsed() >= Duration::from_millis(500));
    assert!(
        stdout.contains("recorded 0 messages on 0 channels"),
        "{stdout}"
    );
    let log = mineloop_recorder::info(&out).expect("valid mcap");
    assert_eq!(log.messages, 0);
    let meta = log.metadata.expect("mineloop metadata");
    assert_eq!(meta.get("session"), Some(&session));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigterm_then_sigint_leave_a_finished_recording_of_every_message() {
    let dir = temp_dir("sigterm");
    let out = dir.join("nested/dir/x.mcap");
    let session_id = unique_session("sigterm");
    let keys = Keys::new(&session_id).expect("valid id");
    let port = free_port();
    let mut rec = Recorder::spawn(
        &dir,
        &[
            "record",
            "--session",
            &session_id,
            "--out",
            out.to_str().expect("utf-8 path"),
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
        ],
    );
    let session = test_session(port);
    wait_for_recorder(&session, &keys, &rec);

    let key = keys.key(&Topic::Ego);
    for i in 0..20u64 {
        let ego = EgoState {
            speed: i as f64,
            ..Default::default()
        };
        put(&session, &key, encode(&ego), i, i * 50_000_000);
    }
    // Let the samples cross the loopback link before the signal.
    std::thread::sleep(Duration::from_secs(1));
    rec.signal(libc::SIGTERM);
    // A second signal (Ctrl-C reaching the process group as well) must not
    // abort the finishing recorder.
    rec.signal(libc::SIGINT);
    let (status, summary) = rec.wait(Duration::from_secs(15));
    let _ = session.close().wait();
    assert!(status.success(), "{status:?}; stderr:\n{}", rec.stderr());
    assert!(
        summary.contains("recorded 20 messages on 1 channels"),
        "{summary}"
    );

    let o = run(&["info", out.to_str().expect("utf-8 path")]);
    assert!(o.status.success(), "{o:?}");
    let text = stdout(&o);
    let ego_line = text
        .lines()
        .find(|l| l.trim_start().starts_with("/sim/ego"))
        .unwrap_or_else(|| panic!("no /sim/ego line in:\n{text}"));
    assert!(
        ego_line.split_whitespace().nth(1) == Some("20"),
        "{ego_line}"
    );
    assert!(ego_line.contains("mineloop.v1.EgoState"), "{ego_line}");

    let log = mineloop_recorder::info(&out).expect("info");
    assert!(log.from_summary, "the file was finished");
    let ego = log.channel("/sim/ego").expect("ego channel");
    assert_eq!(ego.messages, 20);
    assert_eq!(ego.first_log_time, Some(0));
    assert_eq!(ego.last_log_time, Some(19 * 50_000_000));
    let msgs = mineloop_recorder::read_messages(&out).expect("read");
    let speeds: Vec<f64> = msgs
        .iter()
        .map(|m| {
            <EgoState as prost::Message>::decode(m.data.as_slice())
                .expect("ego")
                .speed
        })
        .collect();
    assert_eq!(speeds, (0..20).map(|i| i as f64).collect::<Vec<_>>());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn until_episode_end_stops_after_the_finished_status() {
    let dir = temp_dir("episode");
    let out = dir.join("ep.mcap");
    let session_id = unique_session("episode");
    let keys = Keys::new(&session_id).expect("valid id");
    let port = free_port();
    let mut rec = Recorder::spawn(
        &dir,
        &[
            "record",
            "--session",
            &session_id,
            "--out",
            out.to_str().expect("utf-8 path"),
            "--until-episode-end",
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
        ],
    );
    let session = test_session(port);
    wait_for_recorder(&session, &keys, &rec);

    let status_key = keys.key(&Topic::Status);
    let status = |state: EpisodeState, ticks: u64| {
        encode(&EpisodeStatus {
            state: state as i32,
            ticks,
            ..Default::default()
        })
    };
    put(
        &session,
        &status_key,
        status(EpisodeState::Running, 1),
        1,
        50_000_000,
    );
    // Undecodable status: recorded raw, does not stop the recording.
    put(
        &session,
        &status_key,
        vec![0xff, 0xff, 0xff],
        2,
        100_000_000,
    );
    put(
        &session,
        &keys.key(&Topic::Ego),
        encode(&EgoState::default()),
        2,
        100_000_000,
    );
    put(
        &session,
        &status_key,
        status(EpisodeState::Finished, 3),
        3,
        150_000_000,
    );

    let (exit, stdout) = rec.wait(Duration::from_secs(15));
    let _ = session.close().wait();
    assert!(exit.success(), "{exit:?}; stderr:\n{}", rec.stderr());
    assert!(
        stdout.contains("recorded 4 messages on 2 channels"),
        "{stdout}"
    );
    let last = mineloop_recorder::last_status(&out)
        .expect("read")
        .expect("a status");
    assert_eq!(last.state(), EpisodeState::Finished);
    assert_eq!(last.ticks, 3);
    let log = mineloop_recorder::info(&out).expect("info");
    assert_eq!(log.channel("/sim/status").map(|c| c.messages), Some(3));
    assert_eq!(log.end_time, 150_000_000);
    let _ = std::fs::remove_dir_all(&dir);
}
