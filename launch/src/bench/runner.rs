//! The benchmark runner: a coordinator hands routes to worker processes
//! over Zenoh and keeps a results journal; workers run each route as a
//! closed-loop episode (`mineloop run`'s simulator, policy and recorder) and
//! score it from its log.
//!
//! Keys, under `mineloop-bench/<bench id>/`:
//! - `work`: queryable of the coordinator. A worker asks with its id and
//!   gets a route (`Assignment::Route`), `Wait` (all routes are out, one may
//!   come back), or `Done`.
//! - `result`: queryable of the coordinator. A worker sends a route's
//!   result and retries until the coordinator acknowledges it, so no result
//!   is lost to a dropped message.
//! - `worker/<id>`: a worker's liveliness token. When it disappears (the
//!   worker died, its machine went away), the route it held goes back to
//!   the queue.
//!
//! The coordinator writes `journal.jsonl` (one result a line, synced to
//! disk before it is acknowledged), so an interrupted benchmark resumes
//! where it stopped: routes in the journal are not run again. The first
//! result of a route counts; a late duplicate (from a worker thought dead)
//! is dropped. Every route is scored exactly once.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use zenoh::Wait;
use zenoh::sample::SampleKind;

use super::routes::{RouteSet, RouteSpec};
use super::score::{EpisodeScore, score, trace_of_log};
use crate::run::{RunOptions, run};

/// Root of the benchmark keys.
pub const BENCH_ROOT: &str = "mineloop-bench";
/// Attempts a route gets when its runs fail (simulator or policy crashed),
/// before it is recorded as failed with the error.
pub const MAX_ATTEMPTS: u32 = 3;

/// What the coordinator tells a worker that asks for work.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Assignment {
    /// Run this route.
    Route {
        /// The route.
        route: Box<RouteSpec>,
        /// Which attempt (1 for the first).
        attempt: u32,
        /// The policy to drive with.
        policy: String,
        /// A launch file replacing the built-in one (an external policy).
        launch: Option<PathBuf>,
        /// Extra simulator arguments for every route (`--occupancy`).
        sim_args: Vec<String>,
        /// Keep the log of a route passed with no infraction (otherwise it
        /// is deleted once scored: the full sensor logs of a split run to
        /// gigabytes, and a passed route has no event to trace).
        keep_passed_logs: bool,
    },
    /// Nothing to hand out now; ask again shortly.
    Wait,
    /// The benchmark is complete; exit.
    Done,
}

/// The result of one route, as the journal and the results file keep it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RouteResult {
    /// Route id.
    pub id: String,
    /// Its task.
    pub task: String,
    /// Its weather (`clear`, `dust:0.6`, ...).
    pub weather: String,
    /// Its seed.
    pub seed: u64,
    /// The Driving Score (0 to 100; 0 when the route could not be run).
    pub driving_score: f64,
    /// Route completion (percent).
    pub route_completion: f64,
    /// Completed, in time, with no infraction.
    pub success: bool,
    /// The full score; `None` when the route could not be run.
    pub score: Option<EpisodeScore>,
    /// Why it could not be run, when it could not.
    pub error: Option<String>,
    /// The episode's log.
    pub log: PathBuf,
    /// Whether the log was kept (see `--keep-logs`).
    #[serde(default = "yes")]
    pub log_kept: bool,
    /// Which attempt this is.
    pub attempt: u32,
    /// The worker that ran it.
    pub worker: String,
    /// Wall time of the run (s).
    pub wall_s: f64,
}

/// A benchmark that could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// Bad arguments or route set.
    #[error("{0}")]
    Invalid(String),
    /// The output directory belongs to another benchmark.
    #[error("{0}")]
    Mismatch(String),
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A file could not be written or read.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

fn yes() -> bool {
    true
}

fn zerr(e: impl std::fmt::Display) -> BenchError {
    BenchError::Zenoh(e.to_string())
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> BenchError + '_ {
    move |e| BenchError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// `n` of `routes`: the first `n`, or with `spread` `n` evenly spaced (the
/// `k`-th of `n` is route `k * len / n`).
pub fn pick<T>(routes: Vec<T>, n: usize, spread: bool) -> Vec<T> {
    let len = routes.len();
    if n >= len {
        return routes;
    }
    if !spread {
        return routes.into_iter().take(n).collect();
    }
    let want: std::collections::HashSet<usize> = (0..n).map(|k| k * len / n).collect();
    routes
        .into_iter()
        .enumerate()
        .filter(|(i, _)| want.contains(i))
        .map(|(_, r)| r)
        .collect()
}

/// What `mineloop bench` was asked to do.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Policy name.
    pub policy: String,
    /// Split to run.
    pub split: String,
    /// Run only N routes of the split: the first N, or with `spread` N
    /// spread evenly over it.
    pub limit: Option<usize>,
    /// Take the `limit` routes evenly spaced over the split (which lists
    /// them task by task, weather by weather), so that a few cover every
    /// task and weather.
    pub spread: bool,
    /// Local worker processes to start (0: only remote workers).
    pub workers: usize,
    /// Output directory.
    pub out: PathBuf,
    /// Route set file (built-in when `None`).
    pub routes: Option<PathBuf>,
    /// Launch file for every route (an external policy's process).
    pub launch: Option<PathBuf>,
    /// Zenoh endpoint the coordinator listens on.
    pub listen: String,
    /// Zenoh endpoints (a router) the coordinator connects to as well, for
    /// workers that reach it through the router.
    pub connect: Vec<String>,
    /// Benchmark id (unique per invocation unless given).
    pub bench_id: String,
    /// Directory of the MineLoop binaries.
    pub bin_dir: PathBuf,
    /// Show a progress bar.
    pub progress: bool,
    /// Keep the logs of passed routes too.
    pub keep_passed_logs: bool,
    /// Extra simulator arguments for every route.
    pub sim_args: Vec<String>,
    /// What the directory is for: `bench` or `collect` (recorded in its
    /// manifest, so a dataset and a benchmark never share one).
    pub purpose: String,
}

/// The manifest in the output directory: what benchmark it holds.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
struct Manifest {
    route_set: String,
    policy: String,
    split: String,
    #[serde(default)]
    purpose: String,
}

/// Reads the journal, keeping every complete line; a torn last line (the
/// coordinator was killed while writing it) is cut off the file.
pub fn read_journal(path: &Path) -> Result<Vec<RouteResult>, BenchError> {
    let text = match std::fs::read(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io_err(path)(e)),
    };
    let mut out = Vec::new();
    let mut good = 0usize;
    for line in text.split_inclusive(|&b| b == b'\n') {
        if !line.ends_with(b"\n") {
            break;
        }
        match serde_json::from_slice::<RouteResult>(line) {
            Ok(r) => out.push(r),
            Err(e) => {
                tracing::warn!("{}: dropping a damaged journal line: {e}", path.display());
                break;
            }
        }
        good += line.len();
    }
    if good < text.len() {
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(io_err(path))?;
        f.set_len(good as u64).map_err(io_err(path))?;
    }
    Ok(out)
}

struct Journal {
    path: PathBuf,
    file: std::fs::File,
}

impl Journal {
    fn append(&mut self, r: &RouteResult) -> Result<(), BenchError> {
        let mut line = serde_json::to_vec(r).map_err(|e| BenchError::Invalid(e.to_string()))?;
        line.push(b'\n');
        self.file.write_all(&line).map_err(io_err(&self.path))?;
        self.file.sync_data().map_err(io_err(&self.path))
    }
}

fn bench_key(id: &str, what: &str) -> String {
    format!("{BENCH_ROOT}/{id}/{what}")
}

struct LocalWorker {
    id: String,
    child: Child,
}

/// What the coordinator ended with.
#[derive(Debug)]
pub struct BenchOutcome {
    /// One result per selected route, in route-set order.
    pub results: Vec<RouteResult>,
    /// Routes reassigned because their worker disappeared.
    pub reassigned: usize,
    /// Results dropped because the route already had one.
    pub duplicates: usize,
    /// Routes taken from the journal of an earlier run.
    pub resumed: usize,
    /// Wall time (s).
    pub wall_s: f64,
    /// Whether it stopped before every route had a result (Ctrl-C).
    pub interrupted: bool,
    /// The route set's version.
    pub route_set: String,
}

/// A benchmark id unique to this invocation: `prefix`, the time in
/// milliseconds and the process id, in hex.
pub fn new_bench_id(prefix: &str) -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    format!("{prefix}{t:x}{:x}", std::process::id())
}

/// Runs the benchmark: starts the local workers, hands out routes until
/// every selected route has a result, and returns the results.
pub fn coordinate(opts: &BenchOptions, stop: Arc<AtomicBool>) -> Result<BenchOutcome, BenchError> {
    let start = Instant::now();
    let set =
        RouteSet::load(opts.routes.as_deref()).map_err(|e| BenchError::Invalid(e.to_string()))?;
    let mut selected: Vec<RouteSpec> = set.split(&opts.split).into_iter().cloned().collect();
    if selected.is_empty() {
        return Err(BenchError::Invalid(format!(
            "--split {}: no routes (splits: {})",
            opts.split,
            super::routes::SPLITS.join(", ")
        )));
    }
    if let Some(n) = opts.limit {
        selected = pick(selected, n, opts.spread);
    }
    if mineloop_policy::make_policy(&opts.policy).is_none() && opts.launch.is_none() {
        return Err(BenchError::Invalid(format!(
            "--policy: unknown policy {:?} (available: {}; or give --launch FILE for your own)",
            opts.policy,
            mineloop_policy::POLICIES.join(", ")
        )));
    }
    std::fs::create_dir_all(&opts.out).map_err(io_err(&opts.out))?;
    let manifest = Manifest {
        route_set: set.version.clone(),
        policy: opts.policy.clone(),
        split: opts.split.clone(),
        purpose: opts.purpose.clone(),
    };
    let mpath = opts.out.join("bench.json");
    match std::fs::read(&mpath) {
        Ok(bytes) => {
            let old: Manifest = serde_json::from_slice(&bytes).map_err(|e| BenchError::Io {
                path: mpath.clone(),
                message: format!("not a benchmark manifest: {e}"),
            })?;
            if old != manifest {
                return Err(BenchError::Mismatch(format!(
                    "{} holds a {} of policy {} on split {} (routes {}); \
                     use another --out to {} policy {} on split {}",
                    opts.out.display(),
                    if old.purpose == "collect" {
                        "collection"
                    } else {
                        "benchmark"
                    },
                    old.policy,
                    old.split,
                    old.route_set,
                    if manifest.purpose == "collect" {
                        "collect with"
                    } else {
                        "run"
                    },
                    manifest.policy,
                    manifest.split
                )));
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let text = serde_json::to_vec_pretty(&manifest)
                .map_err(|e| BenchError::Invalid(e.to_string()))?;
            std::fs::write(&mpath, text).map_err(io_err(&mpath))?;
        }
        Err(e) => return Err(io_err(&mpath)(e)),
    }
    let jpath = opts.out.join("journal.jsonl");
    let mut done: HashMap<String, RouteResult> = HashMap::new();
    for r in read_journal(&jpath)? {
        done.entry(r.id.clone()).or_insert(r);
    }
    let wanted: std::collections::HashSet<&str> = selected.iter().map(|r| r.id.as_str()).collect();
    let resumed = done.keys().filter(|k| wanted.contains(k.as_str())).count();
    let mut journal = Journal {
        file: std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&jpath)
            .map_err(io_err(&jpath))?,
        path: jpath.clone(),
    };

    let mut queue: VecDeque<(RouteSpec, u32)> = selected
        .iter()
        .filter(|r| !done.contains_key(&r.id))
        .map(|r| (r.clone(), 1))
        .collect();
    let total = selected.len();
    // Route id -> (worker, attempt) for routes handed out.
    let mut out: HashMap<String, (String, u32)> = HashMap::new();
    let mut reassigned = 0usize;
    let mut duplicates = 0usize;

    let args = mineloop_protocol::ZenohArgs {
        connect: opts.connect.clone(),
        listen: vec![opts.listen.clone()],
        zenoh_config: None,
    };
    let config = mineloop_protocol::zenoh_config(&args, &[]).map_err(zerr)?;
    let session = zenoh::open(config).wait().map_err(zerr)?;
    let work = session
        .declare_queryable(bench_key(&opts.bench_id, "work"))
        .wait()
        .map_err(zerr)?;
    let results = session
        .declare_queryable(bench_key(&opts.bench_id, "result"))
        .wait()
        .map_err(zerr)?;
    let members = session
        .liveliness()
        .declare_subscriber(bench_key(&opts.bench_id, "worker/*"))
        .history(true)
        .wait()
        .map_err(zerr)?;

    let logs = opts.out.join("workers");
    std::fs::create_dir_all(&logs).map_err(io_err(&logs))?;
    let mut local: Vec<LocalWorker> = Vec::new();
    let mut spawned = 0usize;
    let spawn = |n: usize| -> Result<LocalWorker, BenchError> {
        let id = format!("w{n}");
        let log = logs.join(format!("{id}.log"));
        let file = std::fs::File::create(&log).map_err(io_err(&log))?;
        let err = file.try_clone().map_err(io_err(&log))?;
        let exe = opts.bin_dir.join("mineloop");
        let child = Command::new(&exe)
            .args([
                "bench-worker",
                "--bench",
                &opts.bench_id,
                "--worker-id",
                &id,
            ])
            .arg("--out")
            .arg(&opts.out)
            .args(["--connect", &opts.listen])
            .stdin(Stdio::null())
            .stdout(file)
            .stderr(err)
            .spawn()
            .map_err(|e| BenchError::Io {
                path: exe.clone(),
                message: format!("cannot start a worker: {e}"),
            })?;
        eprintln!(
            "mineloop bench: worker {id} started (pid {}), log {}",
            child.id(),
            log.display()
        );
        Ok(LocalWorker { id, child })
    };
    if !queue.is_empty() {
        for _ in 0..opts.workers {
            spawned += 1;
            local.push(spawn(spawned)?);
        }
    }
    if opts.workers == 0 && !queue.is_empty() {
        eprintln!(
            "mineloop bench: waiting for workers: mineloop bench-worker --bench {} --connect {} --out DIR",
            opts.bench_id, opts.listen
        );
    }

    let bar = if opts.progress {
        let b = indicatif::ProgressBar::new(total as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {pos}/{len} routes  {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mean_ds = |done: &HashMap<String, RouteResult>| {
        let v: Vec<f64> = done
            .values()
            .filter(|r| wanted.contains(r.id.as_str()))
            .map(|r| r.driving_score)
            .collect();
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let count_done = |done: &HashMap<String, RouteResult>| {
        done.keys().filter(|k| wanted.contains(k.as_str())).count()
    };
    bar.set_position(count_done(&done) as u64);
    bar.set_message(format!("mean DS {:.1}", mean_ds(&done)));

    let mut interrupted = false;
    let respawn_budget = opts.workers * 3;
    while count_done(&done) < total {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let mut idle = true;
        // Membership: a worker that left gives its route back.
        while let Ok(Some(s)) = members.try_recv() {
            idle = false;
            let key = s.key_expr().as_str().to_string();
            let worker = key.rsplit('/').next().unwrap_or_default().to_string();
            if s.kind() == SampleKind::Delete {
                let held: Vec<String> = out
                    .iter()
                    .filter(|(_, (w, _))| *w == worker)
                    .map(|(id, _)| id.clone())
                    .collect();
                for id in held {
                    if let Some((_, attempt)) = out.remove(&id)
                        && !done.contains_key(&id)
                        && let Some(r) = selected.iter().find(|r| r.id == id)
                    {
                        bar.println(format!(
                            "worker {worker} left while running {id}: route reassigned"
                        ));
                        reassigned += 1;
                        // Not the route's fault: the same attempt number.
                        queue.push_front((r.clone(), attempt));
                    }
                }
            }
        }
        while let Ok(Some(q)) = results.try_recv() {
            idle = false;
            let body = q
                .payload()
                .map(|p| p.to_bytes().to_vec())
                .unwrap_or_default();
            let ack = match serde_json::from_slice::<RouteResult>(&body) {
                Ok(r) => {
                    if done.contains_key(&r.id) || !wanted.contains(r.id.as_str()) {
                        duplicates += 1;
                    } else if r.error.is_some() && r.attempt < MAX_ATTEMPTS {
                        bar.println(format!(
                            "{} failed on attempt {} ({}): retrying",
                            r.id,
                            r.attempt,
                            r.error.as_deref().unwrap_or_default()
                        ));
                        out.remove(&r.id);
                        if let Some(spec) = selected.iter().find(|s| s.id == r.id) {
                            queue.push_back((spec.clone(), r.attempt + 1));
                        }
                    } else {
                        journal.append(&r)?;
                        out.remove(&r.id);
                        bar.inc(1);
                        done.insert(r.id.clone(), r);
                        bar.set_message(format!("mean DS {:.1}", mean_ds(&done)));
                    }
                    "ok".to_string()
                }
                Err(e) => format!("error: not a route result: {e}"),
            };
            if let Err(e) = q.reply(q.key_expr().clone(), ack).wait() {
                tracing::warn!("result ack failed: {e}");
            }
        }
        while let Ok(Some(q)) = work.try_recv() {
            idle = false;
            let worker = q
                .payload()
                .map(|p| String::from_utf8_lossy(&p.to_bytes()).to_string())
                .unwrap_or_default();
            let a = match queue.pop_front() {
                Some((route, attempt)) => {
                    out.insert(route.id.clone(), (worker.clone(), attempt));
                    Assignment::Route {
                        route: Box::new(route),
                        attempt,
                        policy: opts.policy.clone(),
                        launch: opts.launch.clone(),
                        sim_args: opts.sim_args.clone(),
                        keep_passed_logs: opts.keep_passed_logs,
                    }
                }
                None if count_done(&done) < total => Assignment::Wait,
                None => Assignment::Done,
            };
            let body = serde_json::to_vec(&a).unwrap_or_default();
            if let Err(e) = q.reply(q.key_expr().clone(), body).wait() {
                tracing::warn!("work reply to {worker} failed: {e}");
                if let Assignment::Route { route, attempt, .. } = a {
                    out.remove(&route.id);
                    queue.push_front((*route, attempt));
                }
            }
        }
        // Local workers that exit early are replaced while work is left.
        let mut i = 0;
        while i < local.len() {
            if let Ok(Some(status)) = local[i].child.try_wait() {
                let w = local.remove(i);
                if count_done(&done) < total && spawned < opts.workers + respawn_budget {
                    bar.println(format!(
                        "worker {} exited ({status}): starting another",
                        w.id
                    ));
                    spawned += 1;
                    local.push(spawn(spawned)?);
                }
            } else {
                i += 1;
            }
        }
        if opts.workers > 0 && local.is_empty() && count_done(&done) < total {
            return Err(BenchError::Invalid(format!(
                "every local worker failed; see {}",
                logs.display()
            )));
        }
        if idle {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    bar.finish_and_clear();
    // Workers ask once more and hear `Done`; answer them for a moment, then
    // stop any that remain.
    let grace = Instant::now();
    while !local.is_empty()
        && grace.elapsed() < Duration::from_secs(if interrupted { 0 } else { 10 })
    {
        while let Ok(Some(q)) = work.try_recv() {
            let body = serde_json::to_vec(&Assignment::Done).unwrap_or_default();
            let _ = q.reply(q.key_expr().clone(), body).wait();
        }
        local.retain_mut(|w| !matches!(w.child.try_wait(), Ok(Some(_))));
        std::thread::sleep(Duration::from_millis(20));
    }
    for w in &mut local {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(w.child.id() as i32, libc::SIGINT);
        }
    }
    for w in &mut local {
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(15) {
            if let Ok(Some(_)) = w.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = w.child.kill();
        let _ = w.child.wait();
    }
    let _ = session.close().wait();
    let results = selected
        .iter()
        .filter_map(|r| done.get(&r.id).cloned())
        .collect();
    Ok(BenchOutcome {
        results,
        reassigned,
        duplicates,
        resumed,
        wall_s: start.elapsed().as_secs_f64(),
        interrupted,
        route_set: set.version,
    })
}

/// What `mineloop bench-worker` was asked to do.
#[derive(Clone, Debug)]
pub struct WorkerOptions {
    /// Benchmark id.
    pub bench_id: String,
    /// This worker's id (unique in the benchmark).
    pub worker_id: String,
    /// The coordinator's endpoint.
    pub connect: String,
    /// Where logs and scenarios go.
    pub out: PathBuf,
    /// Directory of the MineLoop binaries.
    pub bin_dir: PathBuf,
    /// Give up when no coordinator answers for this long.
    pub patience: Duration,
}

/// Runs routes for a coordinator until it says `Done`.
pub fn work(opts: &WorkerOptions, stop: Arc<AtomicBool>) -> Result<usize, BenchError> {
    if !opts
        .worker_id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        || opts.worker_id.is_empty()
    {
        return Err(BenchError::Invalid(format!(
            "--worker-id {:?}: use [A-Za-z0-9_-]",
            opts.worker_id
        )));
    }
    let args = mineloop_protocol::ZenohArgs {
        connect: vec![opts.connect.clone()],
        listen: Vec::new(),
        zenoh_config: None,
    };
    let config = mineloop_protocol::zenoh_config(&args, &["tcp/127.0.0.1:0"]).map_err(zerr)?;
    let session = zenoh::open(config).wait().map_err(zerr)?;
    let _token = session
        .liveliness()
        .declare_token(bench_key(
            &opts.bench_id,
            &format!("worker/{}", opts.worker_id),
        ))
        .wait()
        .map_err(zerr)?;
    let scen_dir = opts.out.join("scenarios");
    let log_dir = opts.out.join("logs");
    std::fs::create_dir_all(&scen_dir).map_err(io_err(&scen_dir))?;
    std::fs::create_dir_all(&log_dir).map_err(io_err(&log_dir))?;
    let mut runs = 0usize;
    let mut last_answer = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let replies = session
            .get(bench_key(&opts.bench_id, "work"))
            .payload(opts.worker_id.clone())
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(zerr)?;
        let mut answer: Option<Assignment> = None;
        while let Ok(reply) = replies.recv() {
            if let Ok(s) = reply.result()
                && let Ok(a) = serde_json::from_slice::<Assignment>(&s.payload().to_bytes())
            {
                answer = Some(a);
            }
        }
        match answer {
            None => {
                if last_answer.elapsed() > opts.patience {
                    return Err(BenchError::Zenoh(format!(
                        "no coordinator answered at {} for {:.0} s",
                        opts.connect,
                        opts.patience.as_secs_f64()
                    )));
                }
                std::thread::sleep(Duration::from_millis(200));
            }
            Some(Assignment::Done) => break,
            Some(Assignment::Wait) => {
                last_answer = Instant::now();
                std::thread::sleep(Duration::from_millis(200));
            }
            Some(Assignment::Route {
                route,
                attempt,
                policy,
                launch,
                sim_args,
                keep_passed_logs,
            }) => {
                let mut result = run_route(opts, &route, attempt, &policy, launch, sim_args, &stop);
                if result.success && !keep_passed_logs && std::fs::remove_file(&result.log).is_ok()
                {
                    result.log_kept = false;
                }
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                runs += 1;
                send_result(&session, opts, &result, &stop)?;
                last_answer = Instant::now();
            }
        }
    }
    let _ = session.close().wait();
    Ok(runs)
}

fn send_result(
    session: &zenoh::Session,
    opts: &WorkerOptions,
    result: &RouteResult,
    stop: &AtomicBool,
) -> Result<(), BenchError> {
    let body = serde_json::to_vec(result).map_err(|e| BenchError::Invalid(e.to_string()))?;
    let since = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let replies = session
            .get(bench_key(&opts.bench_id, "result"))
            .payload(body.clone())
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(zerr)?;
        while let Ok(reply) = replies.recv() {
            if let Ok(s) = reply.result() {
                let ack = String::from_utf8_lossy(&s.payload().to_bytes()).to_string();
                if ack == "ok" {
                    return Ok(());
                }
                return Err(BenchError::Invalid(format!(
                    "coordinator refused a result: {ack}"
                )));
            }
        }
        if since.elapsed() > opts.patience {
            return Err(BenchError::Zenoh(format!(
                "the coordinator at {} did not take the result of {} for {:.0} s",
                opts.connect,
                result.id,
                opts.patience.as_secs_f64()
            )));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    Ok(())
}

/// Runs one route and scores its log.
fn run_route(
    opts: &WorkerOptions,
    route: &RouteSpec,
    attempt: u32,
    policy: &str,
    launch: Option<PathBuf>,
    sim_args: Vec<String>,
    stop: &Arc<AtomicBool>,
) -> RouteResult {
    let log = opts
        .out
        .join("logs")
        .join(format!("{}-a{attempt}.mcap", route.id));
    let mut result = RouteResult {
        id: route.id.clone(),
        task: route.task.clone(),
        weather: route.weather.clone(),
        seed: route.seed,
        driving_score: 0.0,
        route_completion: 0.0,
        success: false,
        score: None,
        error: None,
        log: log.clone(),
        log_kept: true,
        attempt,
        worker: opts.worker_id.clone(),
        wall_s: 0.0,
    };
    let start = Instant::now();
    let outcome = (|| -> Result<(), String> {
        let scenario = route.scenario()?;
        let spath = opts
            .out
            .join("scenarios")
            .join(format!("{}.toml", route.id));
        std::fs::write(&spath, scenario.to_toml())
            .map_err(|e| format!("{}: {e}", spath.display()))?;
        let port = crate::free_port().map_err(|e| format!("no free port: {e}"))?;
        let session = format!(
            "{}-{}-{}",
            &opts.bench_id[..opts.bench_id.len().min(16)],
            opts.worker_id,
            runs_suffix(route, attempt)
        );
        let ropts = RunOptions {
            scenario: spath.display().to_string(),
            policy: policy.to_string(),
            seed: Some(route.seed),
            record: log.clone(),
            mode: "lockstep".into(),
            session,
            launch,
            endpoint: format!("tcp/127.0.0.1:{port}"),
            sim_args,
            policy_args: Vec::new(),
            common_args: Vec::new(),
            // Lockstep runs many times faster than real time; the margin is
            // for slow policies and a loaded machine.
            timeout: Duration::from_secs_f64(route.time_limit_s * 3.0 + 120.0),
            view: None,
            bin_dir: opts.bin_dir.clone(),
        };
        let report = run(&ropts, stop.clone()).map_err(|e| e.to_string())?;
        if report.interrupted && !stop.load(Ordering::Relaxed) {
            tracing::warn!(route = %route.id, "run hit its wall-clock limit; scoring what it logged");
        }
        let trace = trace_of_log(&log).map_err(|e| e.to_string())?;
        let s = score(&trace);
        result.driving_score = s.driving_score;
        result.route_completion = s.route_completion;
        result.success = s.success;
        result.score = Some(s);
        Ok(())
    })();
    if let Err(e) = outcome {
        result.error = Some(e);
    }
    result.wall_s = start.elapsed().as_secs_f64();
    result
}

/// A short, unique, key-safe suffix for a route's session id.
fn runs_suffix(route: &RouteSpec, attempt: u32) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in route.id.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    format!("{:08x}-a{attempt}", h as u32)
}

/// Totals over results, by a key.
pub fn group(
    results: &[RouteResult],
    key: impl Fn(&RouteResult) -> String,
) -> BTreeMap<String, Vec<&RouteResult>> {
    let mut m: BTreeMap<String, Vec<&RouteResult>> = BTreeMap::new();
    for r in results {
        m.entry(key(r)).or_default().push(r);
    }
    m
}

/// A result for tests of what consumes results.
#[cfg(test)]
pub(crate) fn sample_result(
    id: &str,
    task: &str,
    weather: &str,
    driving_score: f64,
    success: bool,
) -> RouteResult {
    RouteResult {
        id: id.into(),
        task: task.into(),
        weather: weather.into(),
        seed: 1,
        driving_score,
        route_completion: driving_score,
        success,
        score: None,
        error: None,
        log: PathBuf::from("x.mcap"),
        log_kept: true,
        attempt: 1,
        worker: "w1".into(),
        wall_s: 1.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spread_pick_covers_the_split_evenly() {
        let v: Vec<usize> = (0..25).collect();
        assert_eq!(pick(v.clone(), 5, false), vec![0, 1, 2, 3, 4]);
        assert_eq!(pick(v.clone(), 5, true), vec![0, 5, 10, 15, 20]);
        assert_eq!(pick(v.clone(), 13, true).len(), 13);
        assert_eq!(pick(v.clone(), 40, true), v);
    }

    fn result(id: &str) -> RouteResult {
        sample_result(id, "haul-road", "clear", 50.0, false)
    }

    #[test]
    fn a_torn_journal_line_is_cut_and_the_rest_kept() {
        let dir = std::env::temp_dir().join(format!("mineloop-journal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("journal.jsonl");
        let mut text = String::new();
        for id in ["a", "b"] {
            text.push_str(&serde_json::to_string(&result(id)).expect("json"));
            text.push('\n');
        }
        let good = text.len();
        text.push_str("{\"id\": \"c\", \"task");
        std::fs::write(&path, &text).expect("write");
        let read = read_journal(&path).expect("read");
        assert_eq!(read.len(), 2);
        assert_eq!(read[1], result("b"));
        assert_eq!(std::fs::metadata(&path).expect("meta").len() as usize, good);
        // Reading again changes nothing.
        assert_eq!(read_journal(&path).expect("again").len(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
