//! `mineloop run`: starts the processes of a launch file, supervises them,
//! propagates Ctrl-C, and reports the episode from its MCAP log.

use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::launchfile::{LaunchFile, Node, expand};

/// What `mineloop run` was asked to do.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Scenario name or file.
    pub scenario: String,
    /// Policy name, or `external` to leave the policy out.
    pub policy: String,
    /// Episode seed (the scenario's when `None`).
    pub seed: Option<u64>,
    /// MCAP file to write.
    pub record: PathBuf,
    /// `lockstep` or `realtime`.
    pub mode: String,
    /// Session id.
    pub session: String,
    /// Launch file (built-in when `None`).
    pub launch: Option<PathBuf>,
    /// Endpoint the simulator listens on.
    pub endpoint: String,
    /// Extra arguments for the simulator (e.g. LiDAR overrides).
    pub sim_args: Vec<String>,
    /// Extra arguments for the policy node (e.g. a control script).
    pub policy_args: Vec<String>,
    /// Extra arguments for every node (Zenoh config file).
    pub common_args: Vec<String>,
    /// Hard limit on the whole run.
    pub timeout: Duration,
    /// Also serve the session live to Foxglove on this WebSocket port
    /// (`mineloop-recorder view`, a node with role `viewer` that the
    /// simulator waits for).
    pub view: Option<u16>,
    /// Directory holding the MineLoop binaries.
    pub bin_dir: PathBuf,
}

/// The episode as read back from its log.
#[derive(Clone, Debug)]
pub struct RunReport {
    /// Final status from the log, when the episode got that far.
    pub status: Option<mineloop_protocol::v1::EpisodeStatus>,
    /// The log.
    pub record: PathBuf,
    /// Messages in the log.
    pub messages: u64,
    /// Wall time of the whole run (s).
    pub wall_s: f64,
    /// Whether the run was interrupted (Ctrl-C, timeout).
    pub interrupted: bool,
}

/// A run that failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The launch file is unusable.
    #[error(transparent)]
    Launch(#[from] crate::launchfile::LaunchError),
    /// A substitution could not be filled.
    #[error("{0}")]
    Expand(String),
    /// A binary could not be started.
    #[error("cannot start node {node} ({exec}): {source}")]
    Spawn {
        /// Node name.
        node: String,
        /// Executable.
        exec: String,
        /// Why.
        source: std::io::Error,
    },
    /// A node failed.
    #[error("node {node} exited with {status}; see its messages above")]
    NodeFailed {
        /// Node name.
        node: String,
        /// Its exit status.
        status: ExitStatus,
    },
    /// The log could not be read.
    #[error("log {path}: {message}")]
    Log {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

struct Running {
    name: String,
    role: String,
    child: Child,
    status: Option<ExitStatus>,
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on our own child's pid has no memory-safety effect.
    unsafe {
        libc::kill(child.id() as i32, sig);
    }
}

fn resolve(exec: &str, bin_dir: &Path) -> PathBuf {
    let local = bin_dir.join(exec);
    if !exec.contains('/') && local.exists() {
        local
    } else {
        PathBuf::from(exec)
    }
}

/// Runs a closed-loop episode; `stop` is set by Ctrl-C/SIGTERM handlers.
pub fn run(opts: &RunOptions, stop: Arc<AtomicBool>) -> Result<RunReport, RunError> {
    let lf = LaunchFile::load(opts.launch.as_deref())?;
    let external = opts.policy == "external";
    let viewer = opts.view.map(|port| Node {
        name: "viewer".into(),
        exec: "mineloop-recorder".into(),
        role: "viewer".into(),
        args: [
            "view",
            "--session",
            "{session}",
            "--connect",
            "{endpoint}",
            "--until-episode-end",
            "--port",
            &port.to_string(),
        ]
        .map(String::from)
        .to_vec(),
    });
    let nodes: Vec<_> = lf
        .node
        .iter()
        .chain(viewer.as_ref())
        .filter(|n| !(external && n.role == "policy"))
        .collect();
    let mut wait_for: Vec<&str> = nodes
        .iter()
        .filter(|n| matches!(n.role.as_str(), "policy" | "recorder" | "viewer"))
        .map(|n| n.role.as_str())
        .collect();
    if external {
        wait_for.push("policy");
    }
    if let Some(parent) = opts.record.parent()
        && !parent.as_os_str().is_empty()
    {
        std::fs::create_dir_all(parent).map_err(|e| RunError::Log {
            path: opts.record.clone(),
            message: format!("cannot create its directory: {e}"),
        })?;
    }
    let mut vars = BTreeMap::new();
    vars.insert("session", opts.session.clone());
    vars.insert("endpoint", opts.endpoint.clone());
    vars.insert("scenario", opts.scenario.clone());
    vars.insert(
        "seed",
        opts.seed
            .map_or_else(|| "scenario".into(), |s| s.to_string()),
    );
    vars.insert("mode", opts.mode.clone());
    vars.insert("record", opts.record.display().to_string());
    vars.insert("policy", opts.policy.clone());
    vars.insert("wait_for", wait_for.join(","));

    let start = Instant::now();
    let mut running: Vec<Running> = Vec::new();
    let result = (|| {
        for n in &nodes {
            let mut args = Vec::new();
            let mut i = 0;
            while i < n.args.len() {
                let a = expand(&n.args[i], &vars, &n.name).map_err(RunError::Expand)?;
                // `--seed scenario` means: let the simulator use the scenario's seed.
                if a == "--seed"
                    && n.args.get(i + 1).map(String::as_str) == Some("{seed}")
                    && opts.seed.is_none()
                {
                    i += 2;
                    continue;
                }
                args.push(a);
                i += 1;
            }
            match n.role.as_str() {
                "sim" => args.extend(opts.sim_args.iter().cloned()),
                "policy" => args.extend(opts.policy_args.iter().cloned()),
                _ => {}
            }
            args.extend(opts.common_args.iter().cloned());
            let exec = resolve(&n.exec, &opts.bin_dir);
            tracing::debug!(node = %n.name, ?exec, ?args, "starting");
            // Own process group: a terminal's Ctrl-C reaches only this
            // supervisor, which then stops the nodes in order (simulator
            // first, recorder last) so the log gets the final status.
            let mut cmd = Command::new(&exec);
            // SAFETY: prctl(2) is async-signal-safe and touches no memory of
            // ours; it runs in the child between fork and exec.
            unsafe {
                cmd.pre_exec(|| {
                    // If this supervisor dies without stopping its nodes
                    // (killed outright), they are stopped as by Ctrl-C, so
                    // no simulator or recorder outlives it.
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGINT);
                    Ok(())
                });
            }
            let child = cmd
                .args(&args)
                .process_group(0)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .spawn()
                .map_err(|source| RunError::Spawn {
                    node: n.name.clone(),
                    exec: exec.display().to_string(),
                    source,
                })?;
            running.push(Running {
                name: n.name.clone(),
                role: n.role.clone(),
                child,
                status: None,
            });
        }
        if external {
            eprintln!(
                "mineloop: waiting for an external policy: session {}, endpoint {} (see protocol/README.md)",
                opts.session, opts.endpoint
            );
        }
        supervise(&mut running, opts, &stop, start)
    })();
    // Whatever happened, leave no process behind.
    for r in running.iter_mut().filter(|r| r.status.is_none()) {
        signal(&r.child, libc::SIGINT);
    }
    let grace = Instant::now();
    for r in running.iter_mut().filter(|r| r.status.is_none()) {
        while grace.elapsed() < Duration::from_secs(10) {
            if let Ok(Some(st)) = r.child.try_wait() {
                r.status = Some(st);
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        if r.status.is_none() {
            let _ = r.child.kill();
            r.status = r.child.wait().ok();
        }
    }
    let interrupted = result?;
    let failed = running
        .iter()
        .find(|r| r.status.is_some_and(|s| !s.success()) && !interrupted);
    if let Some(r) = failed
        && let Some(status) = r.status
    {
        return Err(RunError::NodeFailed {
            node: r.name.clone(),
            status,
        });
    }
    let info = mineloop_recorder::info(&opts.record).map_err(|e| RunError::Log {
        path: opts.record.clone(),
        message: e.to_string(),
    })?;
    let status = mineloop_recorder::last_status(&opts.record).map_err(|e| RunError::Log {
        path: opts.record.clone(),
        message: e.to_string(),
    })?;
    Ok(RunReport {
        status,
        record: opts.record.clone(),
        messages: info.messages,
        wall_s: start.elapsed().as_secs_f64(),
        interrupted,
    })
}

/// Waits for the episode to end. Returns whether it was interrupted.
fn supervise(
    running: &mut [Running],
    opts: &RunOptions,
    stop: &AtomicBool,
    start: Instant,
) -> Result<bool, RunError> {
    let mut sim_done_at: Option<Instant> = None;
    loop {
        for r in running.iter_mut().filter(|r| r.status.is_none()) {
            if let Ok(Some(st)) = r.child.try_wait() {
                r.status = Some(st);
                if !st.success() && !stop.load(Ordering::Relaxed) {
                    return Err(RunError::NodeFailed {
                        node: r.name.clone(),
                        status: st,
                    });
                }
                if r.role == "sim" {
                    sim_done_at = Some(Instant::now());
                }
            }
        }
        if running.iter().all(|r| r.status.is_some()) {
            return Ok(stop.load(Ordering::Relaxed));
        }
        if stop.load(Ordering::Relaxed) {
            shut_down_in_order(running);
            return Ok(true);
        }
        // The recorder stops itself on the final status and the policy on
        // the same; nudge whatever lingers after the simulator has ended.
        if let Some(t) = sim_done_at
            && t.elapsed() > Duration::from_secs(15)
        {
            for r in running.iter().filter(|r| r.status.is_none()) {
                signal(&r.child, libc::SIGINT);
            }
            sim_done_at = None;
        }
        if start.elapsed() > opts.timeout {
            eprintln!(
                "mineloop: run exceeded {:.0} s; stopping it",
                opts.timeout.as_secs_f64()
            );
            shut_down_in_order(running);
            return Ok(true);
        }
        std::thread::sleep(Duration::from_millis(25));
    }
}

fn wait_role(running: &mut [Running], role: &str, limit: Duration) {
    let start = Instant::now();
    for r in running
        .iter_mut()
        .filter(|r| r.role == role && r.status.is_none())
    {
        while start.elapsed() < limit {
            if let Ok(Some(st)) = r.child.try_wait() {
                r.status = Some(st);
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// Stops the simulator and policy first, then gives the recorder time to
/// receive the final status (it stops itself on it) before interrupting it.
fn shut_down_in_order(running: &mut [Running]) {
    for r in running
        .iter()
        .filter(|r| r.status.is_none() && r.role != "recorder")
    {
        signal(&r.child, libc::SIGINT);
    }
    wait_role(running, "sim", Duration::from_secs(10));
    wait_role(running, "recorder", Duration::from_secs(5));
    for r in running.iter().filter(|r| r.status.is_none()) {
        signal(&r.child, libc::SIGINT);
    }
}

/// Prints a report like a test runner's summary.
pub fn print_report(r: &RunReport) {
    println!("MineLoop episode");
    match &r.status {
        Some(st) => {
            let term = mineloop_protocol::v1::Termination::try_from(st.termination)
                .map(|t| {
                    t.as_str_name()
                        .trim_start_matches("TERMINATION_")
                        .to_lowercase()
                })
                .unwrap_or_else(|_| "unknown".into());
            let state = mineloop_protocol::v1::EpisodeState::try_from(st.state)
                .map(|t| {
                    t.as_str_name()
                        .trim_start_matches("EPISODE_STATE_")
                        .to_lowercase()
                })
                .unwrap_or_else(|_| "unknown".into());
            println!("  scenario          {} (seed {})", st.scenario, st.seed);
            println!("  state             {state}");
            println!("  termination       {term}");
            println!("  route completion  {:.1} %", 100.0 * st.route_completion);
            println!(
                "  ticks             {} ({:.1} s simulated)",
                st.ticks, st.sim_time_s
            );
            println!(
                "  episode wall time {:.1} s (run total {:.1} s)",
                st.wall_time_s, r.wall_s
            );
            println!(
                "  controls          {} rejected, {} clamped, {} for a wrong tick, {} timed out",
                st.controls_rejected,
                st.controls_clamped,
                st.controls_wrong_tick,
                st.control_timeouts
            );
        }
        None => println!("  no episode status in the log (interrupted before tick 0?)"),
    }
    if r.interrupted {
        println!("  interrupted       yes");
    }
    println!(
        "  log               {} ({} messages)",
        r.record.display(),
        r.messages
    );
}
