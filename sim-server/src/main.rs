//! `mineloop-sim`: the MineLoop simulator process.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use clap::Parser;
use mineloop_protocol::ZenohArgs;
use mineloop_sim::{DEFAULT_SCENARIO, Scenario, ServerOptions, Simulation, StepMode};

/// Runs one MineLoop episode and serves it over Zenoh.
#[derive(Parser, Debug)]
#[command(name = "mineloop-sim", version, about)]
struct Args {
    /// Built-in scenario name or scenario TOML file.
    #[arg(long, default_value = DEFAULT_SCENARIO)]
    scenario: String,
    /// Episode seed (defaults to the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Session id: all keys live under mineloop/<session>/.
    #[arg(long, default_value = "default")]
    session: String,
    /// Stepping mode.
    #[arg(long, value_enum, default_value_t = StepMode::Lockstep)]
    mode: StepMode,
    /// Roles whose liveliness must be seen before tick 0 (comma separated:
    /// policy, recorder, viewer).
    #[arg(long, value_delimiter = ',')]
    wait_for: Vec<String>,
    /// Seconds to wait for them.
    #[arg(long, default_value_t = 60.0)]
    startup_timeout: f64,
    /// Episode id written into clock and status.
    #[arg(long)]
    episode_id: Option<String>,
    /// Override every LiDAR's column count (lighter sweeps for quick runs).
    #[arg(long)]
    lidar_columns: Option<u32>,
    /// Override every LiDAR's beam count.
    #[arg(long)]
    lidar_beams: Option<u32>,
    /// Take the LiDARs and cameras of another scenario (a built-in name or
    /// a TOML file), e.g. `haul-road-full-suite` for four OS2-128 and six
    /// cameras.
    #[arg(long, value_name = "SCENARIO")]
    sensors: Option<String>,
    /// Run with no LiDAR at all.
    #[arg(long)]
    no_lidar: bool,
    /// Compute and publish the occupancy ground truth (`gt/occupancy`) on
    /// keyframes, whatever the scenario says.
    #[arg(long)]
    occupancy: bool,
    /// Threads to cast LiDAR rays with (default: every core). The points do
    /// not depend on it.
    #[arg(long, value_name = "N")]
    lidar_threads: Option<usize>,
    /// Override the scenario's weather: KIND or KIND:INTENSITY, with KIND
    /// one of clear, dust, fog, rain, night and INTENSITY in [0, 1]
    /// (default 0.5), e.g. `dust:0.8`.
    #[arg(long, value_name = "KIND[:INTENSITY]", value_parser = mineloop_sim::weather::WeatherSpec::parse_cli)]
    weather: Option<mineloop_sim::weather::WeatherSpec>,
    /// Override the scenario's time limit (s).
    #[arg(long)]
    time_limit: Option<f64>,
    /// Override how long lockstep tick k waits for its control (ms).
    #[arg(long)]
    control_timeout_ms: Option<u64>,
    /// Override how many consecutive control timeouts end the episode.
    #[arg(long)]
    max_consecutive_timeouts: Option<u32>,
    /// Write per-tick lockstep round trips (JSON) here when the episode ends.
    #[arg(long)]
    stats_out: Option<std::path::PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> ExitCode {
    mineloop_protocol::init_logging("info,zenoh=warn");
    let args = Args::parse();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mineloop-sim: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let mut scenario = Scenario::load(&args.scenario)?;
    if let Some(from) = &args.sensors {
        let other = Scenario::load(from).map_err(|e| anyhow::anyhow!("--sensors: {e}"))?;
        scenario.lidar = other.lidar;
        scenario.camera = other.camera;
    }
    if args.no_lidar {
        scenario.lidar.clear();
    }
    if args.occupancy {
        scenario.occupancy.enabled = true;
    }
    for l in &mut scenario.lidar {
        if let Some(c) = args.lidar_columns {
            l.columns = c.clamp(1, 4096);
        }
        if let Some(b) = args.lidar_beams {
            l.beams = b.clamp(1, 512);
        }
    }
    if let Some(w) = args.weather {
        scenario.weather = w;
    }
    if let Some(t) = args.time_limit {
        anyhow::ensure!(
            t.is_finite() && t > 0.0,
            "--time-limit must be a positive number of seconds, got {t}"
        );
        scenario.episode.time_limit_s = t;
    }
    if let Some(ms) = args.control_timeout_ms {
        anyhow::ensure!(ms > 0, "--control-timeout-ms must be at least 1");
        scenario.episode.control_timeout_ms = ms;
    }
    if let Some(n) = args.max_consecutive_timeouts {
        scenario.episode.max_consecutive_timeouts = n;
    }
    for role in &args.wait_for {
        anyhow::ensure!(
            ["policy", "recorder", "viewer"].contains(&role.as_str()),
            "--wait-for: unknown role {role:?} (expected policy, recorder, viewer)"
        );
    }
    anyhow::ensure!(
        args.startup_timeout.is_finite() && args.startup_timeout > 0.0,
        "--startup-timeout must be a positive number of seconds"
    );
    let seed = args.seed.unwrap_or(scenario.seed);
    let mut sim = Simulation::new(scenario, seed)?;
    if let Some(n) = args.lidar_threads {
        anyhow::ensure!(n >= 1, "--lidar-threads must be at least 1");
        sim.lidar_threads = n;
    }
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;
    let opts = ServerOptions {
        episode_id: args
            .episode_id
            .unwrap_or_else(|| format!("{}-{seed}", args.session)),
        session: args.session,
        mode: args.mode,
        zenoh: args.zenoh,
        wait_for: args.wait_for,
        startup_timeout: Duration::from_secs_f64(args.startup_timeout),
    };
    let out = mineloop_sim::serve(sim, &opts, stop)?;
    if let Some(path) = &args.stats_out {
        let json = format!(
            "{{\"ticks\": {}, \"wall_time_s\": {}, \"sim_time_s\": {}, \"round_trips_us\": [{}]}}\n",
            out.ticks,
            out.wall_time_s,
            out.sim_time_s,
            out.round_trips_us
                .iter()
                .map(|v| format!("{v:.2}"))
                .collect::<Vec<_>>()
                .join(",")
        );
        std::fs::write(path, json)
            .map_err(|e| anyhow::anyhow!("--stats-out {}: {e}", path.display()))?;
    }
    println!(
        "episode {}: {:?}, route completion {:.1} %, {} ticks, {:.1} s simulated in {:.1} s",
        opts.episode_id,
        out.termination,
        100.0 * out.route_completion,
        out.ticks,
        out.sim_time_s,
        out.wall_time_s
    );
    Ok(())
}
