//! `mineloop`: the MineLoop command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use clap::{Parser, Subcommand};
use mineloop_launch::run::{RunOptions, print_report, run};
use mineloop_protocol::ZenohArgs;

/// MineLoop: closed-loop simulation of open-pit mines.
#[derive(Parser, Debug)]
#[command(name = "mineloop", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run one closed-loop episode: simulator, policy and recorder as three
    /// processes over Zenoh, then print the outcome and where the log is.
    Run(Box<RunArgs>),
    /// Print the channels, message counts and time range of an MCAP log.
    Info {
        /// The log.
        file: PathBuf,
    },
    /// Re-publish a recorded session onto Zenoh with its original timing.
    Replay(Box<ReplayArgs>),
    /// Serve a live session (or a replay) to the Foxglove app over its
    /// WebSocket protocol: open ws://127.0.0.1:8765 in Foxglove.
    View(Box<mineloop_recorder::live::ViewArgs>),
    /// Copy the readable part of a damaged log (e.g. its recorder was
    /// killed) into a new, complete MCAP file.
    Recover {
        /// The damaged log.
        file: PathBuf,
        /// The recovered log to write.
        #[arg(short = 'o', long = "out", value_name = "OUT.mcap")]
        out: PathBuf,
    },
    /// Evaluate a policy open loop against a log: replay it tick by tick to
    /// the policy and compare its controls with the ones that were applied.
    EvalReplay {
        /// The log.
        file: PathBuf,
        /// Policy to evaluate.
        #[arg(long, default_value = "route-follower")]
        policy: String,
        /// How long to wait for the policy's answer to each tick (s).
        #[arg(long, default_value_t = 5.0)]
        tick_timeout: f64,
    },
    /// Run the closed-loop benchmark: the routes of a split, scored with
    /// Driving Score and Success Rate, on worker processes; or list them.
    Bench(Box<BenchArgs>),
    /// Collect the planning dataset's logs: the privileged expert drives the
    /// routes of a split with the occupancy ground truth on, every log kept
    /// (resumable, several workers at once). `mineloop export` reads them.
    Collect(Box<CollectArgs>),
    /// Convert collected logs into a dataset: nuScenes tables and files
    /// that the nuScenes devkit loads, or the planning extras (ego state,
    /// command, target point, future trajectory, current and future
    /// occupancy) as memory-mappable NumPy arrays; with a statistics report.
    Export(Box<ExportArgs>),
    /// A benchmark worker: asks a coordinator (`mineloop bench`) for routes
    /// over Zenoh and runs them. `mineloop bench` starts these itself; start
    /// more on other machines with `--connect` to the coordinator.
    BenchWorker(Box<BenchWorkerArgs>),
    /// Score an episode from its log: route completion, infractions,
    /// Driving Score, success, efficiency, comfort, smallest TTC.
    Score {
        /// The log.
        file: PathBuf,
        /// Print the score as JSON (the results file's format).
        #[arg(long)]
        json: bool,
    },
    /// Scene tools.
    Scene {
        #[command(subcommand)]
        command: SceneCmd,
    },
    /// Scenario tools.
    Scenario {
        #[command(subcommand)]
        command: ScenarioCmd,
    },
    /// Re-simulate a logged episode: the same scene and the logged controls
    /// up to a tick (bit-identical), then another policy, closed loop.
    Resim(Box<ResimArgs>),
}

#[derive(Subcommand, Debug)]
enum SceneCmd {
    /// Write a bird's-eye PNG of a scene: terrain, haul road, route, and
    /// optionally the trajectory driven in a log.
    Render {
        /// Built-in scenario name or scenario TOML file.
        #[arg(long, default_value = mineloop_sim::DEFAULT_SCENARIO)]
        scenario: String,
        /// Seed (defaults to the scenario's).
        #[arg(long)]
        seed: Option<u64>,
        /// Draw the ego trajectory of this log; its scenario and seed are
        /// used when --scenario and --seed are not given.
        #[arg(long)]
        log: Option<PathBuf>,
        /// The PNG to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a scene as a map (docs/MAPS.md): a 16-bit PNG elevation model,
    /// its regions and road centreline as GeoJSON, a `map.toml` manifest,
    /// and a `scenario.toml` that drives the same episode on the map.
    Export {
        /// Built-in scenario name or scenario TOML file.
        #[arg(long, default_value = mineloop_sim::DEFAULT_SCENARIO)]
        scenario: String,
        /// Seed (defaults to the scenario's).
        #[arg(long)]
        seed: Option<u64>,
        /// Directory to write the map into.
        #[arg(long)]
        out: PathBuf,
        /// The elevation model's encoding: `png` (16-bit, placed and scaled
        /// by map.toml) or `geotiff` (float32 metres, placed by its own
        /// GeoTIFF tags, for GIS tools).
        #[arg(long, default_value = "png", value_parser = clap::builder::PossibleValuesParser::new(mineloop_sim::mapfile::DemFormat::NAMES))]
        dem_format: String,
    },
}

#[derive(Subcommand, Debug)]
enum ScenarioCmd {
    /// Print the built-in scenarios, one a line.
    List,
    /// Write stress-test variants of a scenario: every combination of the
    /// given weathers, traffic densities and obstacles, as TOML files that
    /// `--scenario FILE` runs.
    Sweep {
        /// Built-in scenario name or scenario TOML file to vary.
        #[arg(long, default_value = mineloop_sim::DEFAULT_SCENARIO)]
        base: String,
        /// Weathers, comma separated: KIND or KIND:INTENSITY.
        #[arg(long, value_delimiter = ',')]
        weather: Vec<String>,
        /// Traffic densities (machines per km in each lane), comma separated.
        #[arg(long, value_delimiter = ',')]
        density: Vec<f64>,
        /// Obstacles in the ego's lane at 60 % of the road, comma separated:
        /// none, boulder, broken-down-truck, wheel-loader, fallen-material.
        #[arg(long, value_delimiter = ',')]
        obstacle: Vec<String>,
        /// Directory to write the variants into.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(clap::Args, Debug)]
struct ResimArgs {
    /// The log of the original episode.
    file: PathBuf,
    /// Tick from which the new policy drives.
    #[arg(long)]
    from: u64,
    /// Policy that takes over at `--from`.
    #[arg(long, default_value = "route-follower")]
    policy: String,
    /// MCAP log of the re-simulation (default runs/<session>.mcap).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Session id (default: a fresh one).
    #[arg(long)]
    session: Option<String>,
    /// Hard limit on the whole run, in seconds.
    #[arg(long, default_value_t = 900.0)]
    timeout: f64,
}

#[derive(clap::Args, Debug)]
struct ReplayArgs {
    /// The log.
    file: PathBuf,
    /// Speed factor (2 = twice as fast; `inf` = as fast as possible).
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Start again at the offset when the end is reached (until Ctrl-C).
    #[arg(long = "loop")]
    looped: bool,
    /// Seconds of log time to skip.
    #[arg(long, default_value_t = 0.0)]
    start_offset: f64,
    /// Only topics matching this glob (repeatable; `*` within a level, `**` across).
    #[arg(long = "topics", value_name = "GLOB")]
    topics: Vec<String>,
    /// Session id to publish under (default: a fresh `replay-...` id, so a
    /// replay never collides with a live run).
    #[arg(long)]
    session: Option<String>,
    /// Wait for these roles' liveliness before the first message (e.g. recorder).
    #[arg(long, value_delimiter = ',')]
    wait_for: Vec<String>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(clap::Args, Debug)]
struct BenchArgs {
    /// Print the ids of the split's routes, one a line, and exit.
    #[arg(long)]
    list: bool,
    /// Policy to benchmark (with `--launch`, the name it is reported as).
    #[arg(long, default_value = "expert")]
    policy: String,
    /// Split: train, val or test.
    #[arg(long, default_value = "test")]
    split: String,
    /// Only the first N routes of the split.
    #[arg(long)]
    limit: Option<usize>,
    /// Local worker processes (one simulator/policy pair each); 0 waits for
    /// remote workers only.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Output directory: journal, logs, results.json, report.md, plots. An
    /// interrupted benchmark resumes when run again with the same --out.
    #[arg(long)]
    out: Option<PathBuf>,
    /// A route set file instead of the built-in one.
    #[arg(long)]
    routes: Option<PathBuf>,
    /// A launch file for every route (your own policy process; see
    /// launch/launch/closed-loop.toml).
    #[arg(long)]
    launch: Option<PathBuf>,
    /// Endpoint the coordinator listens on for workers (a free loopback
    /// port when absent).
    #[arg(short = 'l', long)]
    listen: Option<String>,
    /// A Zenoh router (or peer) to connect to as well, so that workers
    /// reaching the router find the coordinator (repeatable).
    #[arg(short = 'e', long)]
    connect: Vec<String>,
    /// Benchmark id (workers name it); unique when absent.
    #[arg(long)]
    bench_id: Option<String>,
    /// No progress bar.
    #[arg(long)]
    no_progress: bool,
    /// Which episode logs to keep: `failed` (routes not passed, whose
    /// events you will want to look at) or `all`. A full-sensor log is
    /// about 100 MB a route.
    #[arg(long, default_value = "failed", value_parser = ["failed", "all"])]
    keep_logs: String,
}

#[derive(clap::Args, Debug)]
struct CollectArgs {
    /// Split whose routes are the scenes: train, val or test.
    #[arg(long)]
    split: Option<String>,
    /// Only N scenes of the split, spread evenly over its tasks and
    /// weathers.
    #[arg(long)]
    scenes: Option<usize>,
    /// The paper's scale: 89 scenes (63 train, 13 val, 13 test) into
    /// OUT/train, OUT/val and OUT/test.
    #[arg(long)]
    paper_scale: bool,
    /// Record with the LiDARs and cameras of this scenario instead of each
    /// route's (a built-in name or a TOML file): `haul-road-full-suite`
    /// gives four OS2-128 and six 1920 x 1080 cameras.
    #[arg(long, value_name = "SCENARIO")]
    sensors: Option<String>,
    /// Worker processes.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Output directory (resumes when run again with the same one).
    #[arg(long)]
    out: PathBuf,
    /// A route set file instead of the built-in one.
    #[arg(long)]
    routes: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    no_progress: bool,
}

#[derive(clap::Args, Debug)]
struct ExportArgs {
    /// `nuscenes` (tables and data files) or `planning` (NumPy arrays).
    #[arg(long, value_parser = ["nuscenes", "planning"])]
    format: String,
    /// A collection directory (`mineloop collect --out`), a directory of
    /// logs, or a log; repeat for several (e.g. train and val).
    #[arg(long, required = true)]
    logs: Vec<PathBuf>,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Dataset name: nuScenes tables go to OUT/v1.0-<name>.
    #[arg(long, default_value = "mineloop")]
    name: String,
    /// Future occupancy frames per keyframe (0.5 s apart).
    #[arg(long, default_value_t = 6)]
    future_steps: usize,
    /// No progress bar.
    #[arg(long)]
    no_progress: bool,
}

#[derive(clap::Args, Debug)]
struct BenchWorkerArgs {
    /// The benchmark id the coordinator printed.
    #[arg(long)]
    bench: String,
    /// This worker's id, unique in the benchmark.
    #[arg(long, default_value_t = format!("worker-{}", std::process::id()))]
    worker_id: String,
    /// The coordinator's endpoint.
    #[arg(short = 'e', long)]
    connect: String,
    /// Where this worker writes scenarios and logs.
    #[arg(long)]
    out: PathBuf,
    /// Seconds to wait for an answering coordinator before giving up.
    #[arg(long, default_value_t = 60.0)]
    patience: f64,
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// Built-in scenario name or scenario TOML file.
    #[arg(long, default_value = mineloop_sim::DEFAULT_SCENARIO)]
    scenario: String,
    /// Policy to run, or `external` to wait for one you start yourself.
    #[arg(long, default_value = "route-follower")]
    policy: String,
    /// Episode seed (defaults to the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// MCAP log to write (default runs/<session>.mcap).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Stepping mode.
    #[arg(long, value_parser = ["lockstep", "realtime"], default_value = "lockstep")]
    mode: String,
    /// Session id (default: a fresh one per run).
    #[arg(long)]
    session: Option<String>,
    /// Launch file describing the processes (default: the built-in closed loop).
    #[arg(long)]
    launch: Option<PathBuf>,
    /// Hard limit on the whole run, in seconds.
    #[arg(long, default_value_t = 900.0)]
    timeout: f64,
    /// Override every LiDAR's column count.
    #[arg(long)]
    lidar_columns: Option<u32>,
    /// Run without LiDAR.
    #[arg(long)]
    no_lidar: bool,
    /// Also compute and record the occupancy ground truth (`gt/occupancy`,
    /// a Foxglove VoxelGrid on every keyframe).
    #[arg(long)]
    occupancy: bool,
    /// Override the scenario's time limit (s).
    #[arg(long)]
    time_limit: Option<f64>,
    /// Override the scenario's weather: KIND or KIND:INTENSITY (clear,
    /// dust, fog, rain, night; intensity in [0, 1]), e.g. `fog:0.6`.
    #[arg(long, value_name = "KIND[:INTENSITY]")]
    weather: Option<String>,
    /// Also show the run live in Foxglove: serves the session on this
    /// WebSocket port (8765 when given without a value).
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8765")]
    view: Option<u16>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> ExitCode {
    mineloop_protocol::init_logging("info,zenoh=warn");
    let cli = Cli::parse();
    let result = match cli.command {
        Cmd::Run(a) => cmd_run(*a),
        Cmd::Replay(a) => cmd_replay(*a),
        Cmd::View(a) => cmd_view(&a),
        Cmd::Recover { file, out } => cmd_recover(&file, &out),
        Cmd::Resim(a) => cmd_resim(*a),
        Cmd::EvalReplay {
            file,
            policy,
            tick_timeout,
        } => cmd_eval_replay(&file, &policy, tick_timeout),
        Cmd::Scene {
            command:
                SceneCmd::Render {
                    scenario,
                    seed,
                    log,
                    out,
                },
        } => cmd_render(&scenario, seed, log.as_deref(), &out),
        Cmd::Scene {
            command:
                SceneCmd::Export {
                    scenario,
                    seed,
                    out,
                    dem_format,
                },
        } => cmd_scene_export(&scenario, seed, &out, &dem_format),
        Cmd::Scenario {
            command: ScenarioCmd::List,
        } => {
            for n in mineloop_sim::scenario::builtin_names() {
                println!("{n}");
            }
            Ok(())
        }
        Cmd::Scenario {
            command:
                ScenarioCmd::Sweep {
                    base,
                    weather,
                    density,
                    obstacle,
                    out,
                },
        } => cmd_sweep(&base, &weather, &density, &obstacle, &out),
        Cmd::Score { file, json } => cmd_score(&file, json),
        Cmd::Bench(a) => cmd_bench(*a),
        Cmd::BenchWorker(a) => cmd_bench_worker(*a),
        Cmd::Collect(a) => cmd_collect(*a),
        Cmd::Export(a) => cmd_export(*a),
        Cmd::Info { file } => mineloop_recorder::info(&file)
            .map(|i| print!("{i}"))
            .map_err(anyhow::Error::from),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mineloop: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn fresh_session(prefix: &str) -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    format!("{prefix}-{secs}-{}", std::process::id())
}

fn bin_dir() -> anyhow::Result<PathBuf> {
    Ok(std::env::current_exe()?
        .parent()
        .map(PathBuf::from)
        .unwrap_or_default())
}

fn cmd_bench(a: BenchArgs) -> anyhow::Result<()> {
    use mineloop_launch::bench::{report, routes::RouteSet, runner};
    if a.list {
        let set = RouteSet::load(a.routes.as_deref())?;
        let routes = set.split(&a.split);
        anyhow::ensure!(
            !routes.is_empty(),
            "--split {}: no routes (splits: train, val, test)",
            a.split
        );
        for r in routes.iter().take(a.limit.unwrap_or(usize::MAX)) {
            println!("{}", r.id);
        }
        return Ok(());
    }
    let Some(out) = a.out else {
        anyhow::bail!("--out DIR is needed to run the benchmark (or --list to list routes)");
    };
    let listen = match a.listen {
        Some(l) => l,
        None => format!("tcp/127.0.0.1:{}", mineloop_launch::free_port()?),
    };
    let bench_id = a.bench_id.unwrap_or_else(|| runner::new_bench_id("b"));
    let opts = runner::BenchOptions {
        policy: a.policy.clone(),
        split: a.split.clone(),
        limit: a.limit,
        spread: false,
        workers: a.workers,
        out: out.clone(),
        routes: a.routes.clone(),
        launch: a.launch.clone(),
        listen: listen.clone(),
        connect: a.connect.clone(),
        bench_id: bench_id.clone(),
        bin_dir: bin_dir()?,
        progress: !a.no_progress,
        keep_passed_logs: a.keep_logs == "all",
        sim_args: Vec::new(),
        purpose: "bench".into(),
    };
    eprintln!("mineloop bench: {bench_id}, coordinator at {listen}");
    let Some(outcome) = coordinate_or_resume_later(&opts, "bench")? else {
        return Ok(());
    };
    report::write_reports(&out, &outcome.route_set, &a.policy, &a.split, &outcome)
        .map_err(|e| anyhow::anyhow!(e))?;
    let all: Vec<_> = outcome.results.iter().collect();
    let t = report::totals(&all);
    println!(
        "MineLoop benchmark: {} on {} ({})",
        a.policy, a.split, outcome.route_set
    );
    println!("  routes            {}", t.routes);
    println!("  driving score     {:.1}", t.driving_score);
    println!("  success rate      {:.1} %", t.success_rate);
    println!("  route completion  {:.1} %", t.route_completion);
    println!(
        "  wall time         {:.0} s ({} reassigned, {} resumed)",
        outcome.wall_s, outcome.reassigned, outcome.resumed
    );
    println!("  results           {}", out.join("results.json").display());
    println!("  report            {}", out.join("report.md").display());
    Ok(())
}

/// Runs the coordinator until every route has a result; `None` when
/// Ctrl-C stopped it first (the journal keeps what was done).
fn coordinate_or_resume_later(
    opts: &mineloop_launch::bench::runner::BenchOptions,
    command: &str,
) -> anyhow::Result<Option<mineloop_launch::bench::runner::BenchOutcome>> {
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;
    let outcome = mineloop_launch::bench::runner::coordinate(opts, stop)?;
    if outcome.interrupted {
        eprintln!(
            "mineloop {command}: interrupted with {} routes done; run the same command again to resume",
            outcome.results.len()
        );
        return Ok(None);
    }
    Ok(Some(outcome))
}

fn cmd_export(a: ExportArgs) -> anyhow::Result<()> {
    use mineloop_launch::export::{ExportOptions, Format, export};
    let opts = ExportOptions {
        format: if a.format == "nuscenes" {
            Format::NuScenes
        } else {
            Format::Planning
        },
        logs: a.logs,
        out: a.out,
        name: a.name,
        future_steps: a.future_steps,
        progress: !a.no_progress,
    };
    let s = export(&opts)?;
    println!("MineLoop export: {} ({})", s.format, opts.name);
    println!("  scenes            {}", s.scenes);
    println!("  frames            {}", s.frames);
    println!("  keyframes         {}", s.keyframes);
    match opts.format {
        Format::NuScenes => {
            println!("  sample_data       {}", s.records);
            println!("  annotations       {}", s.annotations);
        }
        Format::Planning => println!("  rows              {}", s.records),
    }
    println!("  bytes on disk     {:.1} MB", s.bytes as f64 / 1e6);
    println!("  wall time         {:.1} s", s.wall_s);
    println!("  dataset           {}", s.root.display());
    println!("  statistics        {}", s.stats.display());
    Ok(())
}

/// The paper's dataset scale: its 89 scenes, split about 70 / 15 / 15
/// (our scenes are longer: 14,722 keyframes against its 11,054).
const PAPER_SCALE: [(&str, usize); 3] = [("train", 63), ("val", 13), ("test", 13)];

fn cmd_collect(a: CollectArgs) -> anyhow::Result<()> {
    if a.paper_scale {
        anyhow::ensure!(
            a.split.is_none() && a.scenes.is_none(),
            "--paper-scale chooses the splits and scenes itself: drop --split and --scenes"
        );
        let start = std::time::Instant::now();
        let (mut scenes, mut frames, mut keyframes, mut bytes) = (0, 0, 0, 0);
        for (split, n) in PAPER_SCALE {
            let Some(s) = collect_split(&a, split, Some(n), &a.out.join(split))? else {
                return Ok(());
            };
            scenes += s.scenes.len();
            frames += s.frames;
            keyframes += s.keyframes;
            bytes += s.bytes;
        }
        println!("MineLoop collection at the paper's scale");
        println!("  scenes            {scenes}");
        println!("  frames            {frames}");
        println!("  keyframes         {keyframes}");
        println!("  bytes on disk     {:.1} GB", bytes as f64 / 1e9);
        println!("  wall time         {:.0} s", start.elapsed().as_secs_f64());
        println!(
            "  export with       mineloop export --logs {0}/train --logs {0}/val --logs {0}/test ...",
            a.out.display()
        );
        return Ok(());
    }
    let split = a
        .split
        .clone()
        .ok_or_else(|| anyhow::anyhow!("--split is required (or --paper-scale)"))?;
    collect_split(&a, &split, a.scenes, &a.out)?;
    Ok(())
}

/// The simulator's arguments for a collection: occupancy on, and the
/// sensors of `--sensors` (checked here, so a bad file fails at once, not
/// in every worker).
fn sim_args_of(a: &CollectArgs) -> anyhow::Result<Vec<String>> {
    let mut args = vec!["--occupancy".to_string()];
    if let Some(s) = &a.sensors {
        mineloop_sim::Scenario::load(s).map_err(|e| anyhow::anyhow!("--sensors: {e}"))?;
        // Workers may run elsewhere: a file is passed by absolute path.
        let p = Path::new(s);
        let arg = if p.exists() {
            std::fs::canonicalize(p)?.display().to_string()
        } else {
            s.clone()
        };
        args.extend(["--sensors".to_string(), arg]);
    }
    Ok(args)
}

fn collect_split(
    a: &CollectArgs,
    split: &str,
    limit: Option<usize>,
    out: &Path,
) -> anyhow::Result<Option<mineloop_launch::bench::CollectionSummary>> {
    use mineloop_launch::bench::runner;
    let listen = format!("tcp/127.0.0.1:{}", mineloop_launch::free_port()?);
    let opts = runner::BenchOptions {
        policy: "expert".into(),
        split: split.to_string(),
        limit,
        spread: true,
        workers: a.workers,
        out: out.to_path_buf(),
        routes: a.routes.clone(),
        launch: None,
        listen: listen.clone(),
        connect: Vec::new(),
        bench_id: runner::new_bench_id("c"),
        bin_dir: bin_dir()?,
        progress: !a.no_progress,
        keep_passed_logs: true,
        sim_args: sim_args_of(a)?,
        purpose: "collect".into(),
    };
    let Some(outcome) = coordinate_or_resume_later(&opts, "collect")? else {
        return Ok(None);
    };
    let summary = mineloop_launch::bench::collection_summary(&outcome.route_set, split, &outcome);
    let path = out.join("collection.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&summary)?)?;
    println!("MineLoop collection: {split} ({})", outcome.route_set);
    println!("  scenes            {}", summary.scenes.len());
    println!("  frames            {}", summary.frames);
    println!("  keyframes         {}", summary.keyframes);
    println!(
        "  expert            DS {:.1}, {} of {} scenes without infraction",
        summary.mean_driving_score,
        summary.scenes.iter().filter(|s| s.success).count(),
        summary.scenes.len()
    );
    println!("  bytes on disk     {:.1} MB", summary.bytes as f64 / 1e6);
    println!("  wall time         {:.0} s", outcome.wall_s);
    println!("  scenes listed in  {}", path.display());
    Ok(Some(summary))
}

fn cmd_bench_worker(a: BenchWorkerArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.patience.is_finite() && a.patience > 0.0,
        "--patience must be a positive number of seconds"
    );
    let opts = mineloop_launch::bench::runner::WorkerOptions {
        bench_id: a.bench,
        worker_id: a.worker_id,
        connect: a.connect,
        out: a.out,
        bin_dir: bin_dir()?,
        patience: Duration::from_secs_f64(a.patience),
    };
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;
    let runs = mineloop_launch::bench::runner::work(&opts, stop)?;
    eprintln!(
        "mineloop bench-worker {}: ran {runs} routes",
        opts.worker_id
    );
    Ok(())
}

fn cmd_score(file: &std::path::Path, json: bool) -> anyhow::Result<()> {
    let trace = mineloop_launch::bench::trace_of_log(file)?;
    let s = mineloop_launch::bench::score(&trace);
    if json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        println!("score of {}", file.display());
        print!("{}", mineloop_launch::bench::describe(&s));
    }
    Ok(())
}

fn cmd_eval_replay(file: &std::path::Path, policy: &str, tick_timeout: f64) -> anyhow::Result<()> {
    if mineloop_policy::make_policy(policy).is_none() {
        anyhow::bail!(
            "--policy: unknown policy {policy:?} (available: {})",
            mineloop_policy::POLICIES.join(", ")
        );
    }
    anyhow::ensure!(
        tick_timeout.is_finite() && tick_timeout > 0.0,
        "--tick-timeout must be a positive number of seconds"
    );
    let r = mineloop_launch::openloop::evaluate(
        file,
        policy,
        &bin_dir()?,
        Duration::from_secs_f64(tick_timeout),
    )?;
    println!(
        "open-loop evaluation of {policy} against {}",
        file.display()
    );
    println!("  ticks answered    {} of {}", r.answered, r.ticks);
    println!(
        "  steer MAE         {:.4} (largest {:.4} at tick {})",
        r.mae_steer, r.max_steer, r.max_steer_tick
    );
    println!("  throttle MAE      {:.4}", r.mae_throttle);
    println!("  brake MAE         {:.4}", r.mae_brake);
    Ok(())
}

fn cmd_scene_export(
    scenario: &str,
    seed: Option<u64>,
    out: &Path,
    dem_format: &str,
) -> anyhow::Result<()> {
    let scn = mineloop_sim::Scenario::load(scenario)?;
    let seed = seed.unwrap_or(scn.seed);
    let format = mineloop_sim::mapfile::DemFormat::from_name(dem_format)
        .ok_or_else(|| anyhow::anyhow!("--dem-format: unknown format {dem_format:?}"))?;
    let path = mineloop_sim::mapfile::export(&scn, seed, out, format)?;
    println!(
        "wrote the map of {} (seed {seed}) to {}",
        scn.name,
        out.display()
    );
    println!("drive it with: mineloop run --scenario {}", path.display());
    Ok(())
}

fn cmd_render(
    scenario: &str,
    seed: Option<u64>,
    log: Option<&std::path::Path>,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    // With a log and no explicit scene, draw the scene the log was driven in.
    let from_log = match log {
        Some(l) if scenario == mineloop_sim::DEFAULT_SCENARIO && seed.is_none() => {
            mineloop_launch::resim::logged_scenario(l)?
        }
        _ => None,
    };
    let (scn, seed) = match from_log {
        Some((scn, s)) => (scn, s),
        None => {
            let scn = mineloop_sim::Scenario::load(scenario)?;
            let s = seed.unwrap_or(scn.seed);
            (scn, s)
        }
    };
    let name = scn.name.clone();
    let sim = mineloop_sim::Simulation::new(scn, seed)?;
    let agents = match log {
        Some(l) => mineloop_launch::render::footprints_in_log(l)?,
        None => mineloop_launch::render::footprints_of(&sim),
    };
    mineloop_launch::render::render(&sim.world, &agents, log, &[], out)?;
    println!("wrote {} ({name} seed {seed})", out.display());
    Ok(())
}

fn cmd_resim(a: ResimArgs) -> anyhow::Result<()> {
    if mineloop_policy::make_policy(&a.policy).is_none() {
        anyhow::bail!(
            "--policy: unknown policy {:?} (available: {})",
            a.policy,
            mineloop_policy::POLICIES.join(", ")
        );
    }
    let session = a.session.unwrap_or_else(|| fresh_session("resim"));
    let work = std::env::temp_dir().join(format!("mineloop-{session}"));
    let plan = mineloop_launch::resim::prepare(&a.file, a.from, &work)?;
    let opts = RunOptions {
        record: a
            .record
            .unwrap_or_else(|| PathBuf::from(format!("runs/{session}.mcap"))),
        scenario: plan.scenario_file.display().to_string(),
        policy: "scripted".into(),
        seed: Some(plan.seed),
        mode: "lockstep".into(),
        endpoint: format!("tcp/127.0.0.1:{}", mineloop_launch::free_port()?),
        session,
        launch: None,
        sim_args: vec![],
        policy_args: vec![
            "--script".into(),
            plan.script_file.display().to_string(),
            "--then".into(),
            a.policy.clone(),
        ],
        common_args: vec![],
        timeout: Duration::from_secs_f64(a.timeout),
        bin_dir: bin_dir()?,
        view: None,
    };
    eprintln!(
        "mineloop: re-simulating {} (scenario {}, seed {}): logged controls for ticks 0..{}, then {}",
        a.file.display(),
        plan.scenario_name,
        plan.seed,
        a.from,
        a.policy
    );
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;
    let report = run(&opts, stop);
    let _ = std::fs::remove_dir_all(&work);
    print_report(&report?);
    Ok(())
}

fn cmd_sweep(
    base: &str,
    weather: &[String],
    density: &[f64],
    obstacle: &[String],
    out: &std::path::Path,
) -> anyhow::Result<()> {
    use mineloop_sim::scenario::ObstacleKind;
    let base = mineloop_sim::Scenario::load(base)?;
    let weathers = weather
        .iter()
        .map(|w| {
            mineloop_sim::weather::WeatherSpec::parse_cli(w)
                .map_err(|e| anyhow::anyhow!("--weather: {e}"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let obstacles = obstacle
        .iter()
        .map(|o| match o.as_str() {
            "none" => Ok(None),
            "boulder" => Ok(Some(ObstacleKind::Boulder)),
            "broken-down-truck" => Ok(Some(ObstacleKind::BrokenDownTruck)),
            "wheel-loader" => Ok(Some(ObstacleKind::WheelLoader)),
            "fallen-material" => Ok(Some(ObstacleKind::FallenMaterial)),
            other => Err(anyhow::anyhow!(
                "--obstacle: unknown obstacle {other:?} (expected none, boulder, broken-down-truck, wheel-loader, fallen-material)"
            )),
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let variants = mineloop_sim::scenario::variants(&base, &weathers, density, &obstacles)?;
    std::fs::create_dir_all(out).map_err(|e| anyhow::anyhow!("creating {}: {e}", out.display()))?;
    for v in &variants {
        let path = out.join(format!("{}.toml", v.name));
        std::fs::write(&path, v.to_toml())
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
        println!("{}", path.display());
    }
    eprintln!(
        "mineloop: wrote {} variants of {}",
        variants.len(),
        base.name
    );
    Ok(())
}

fn cmd_view(a: &mineloop_recorder::live::ViewArgs) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;
    mineloop_recorder::live::view_command(a, &stop)?;
    Ok(())
}

fn cmd_recover(file: &std::path::Path, out: &std::path::Path) -> anyhow::Result<()> {
    print!("{}", mineloop_recorder::recover(file, out)?);
    Ok(())
}

fn cmd_replay(a: ReplayArgs) -> anyhow::Result<()> {
    let session = a
        .session
        .unwrap_or_else(|| format!("replay-{}", std::process::id()));
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;
    let opts = mineloop_recorder::ReplayOptions {
        file: a.file,
        session: session.clone(),
        rate: a.rate,
        looped: a.looped,
        start_offset_s: a.start_offset,
        topics: a.topics,
        zenoh: a.zenoh,
        wait_for: a.wait_for,
        startup_timeout: Duration::from_secs(60),
    };
    eprintln!(
        "mineloop: replaying {} as session {session}",
        opts.file.display()
    );
    let s = mineloop_recorder::replay(&opts, &stop)?;
    println!(
        "replayed {} messages ({} pass(es), {:.1} s of log time) in {:.1} s{}",
        s.messages,
        s.passes,
        s.log_span_s,
        s.wall_s,
        s.truncated
            .map(|t| format!("; log damaged, stopped at: {t}"))
            .unwrap_or_default()
    );
    Ok(())
}

fn cmd_run(a: RunArgs) -> anyhow::Result<()> {
    // Fail early, in this process, on a bad scenario, weather or policy.
    mineloop_sim::Scenario::load(&a.scenario)?;
    if let Some(w) = &a.weather {
        mineloop_sim::weather::WeatherSpec::parse_cli(w)
            .map_err(|e| anyhow::anyhow!("--weather: {e}"))?;
    }
    if a.policy != "external" && mineloop_policy::make_policy(&a.policy).is_none() {
        anyhow::bail!(
            "--policy: unknown policy {:?} (available: {}, external)",
            a.policy,
            mineloop_policy::POLICIES.join(", ")
        );
    }
    anyhow::ensure!(
        a.timeout.is_finite() && a.timeout > 0.0,
        "--timeout must be a positive number of seconds"
    );
    let session = a.session.unwrap_or_else(|| fresh_session("run"));
    mineloop_protocol::Keys::new(&session).map_err(|e| anyhow::anyhow!("--session: {e}"))?;
    let endpoint = match a.zenoh.listen.first() {
        Some(l) => l.clone(),
        None => format!("tcp/127.0.0.1:{}", mineloop_launch::free_port()?),
    };
    let mut sim_args = Vec::new();
    if let Some(c) = a.lidar_columns {
        sim_args.extend(["--lidar-columns".to_string(), c.to_string()]);
    }
    if a.no_lidar {
        sim_args.push("--no-lidar".into());
    }
    if a.occupancy {
        sim_args.push("--occupancy".into());
    }
    if let Some(w) = &a.weather {
        sim_args.extend(["--weather".to_string(), w.clone()]);
    }
    if let Some(t) = a.time_limit {
        sim_args.extend(["--time-limit".to_string(), t.to_string()]);
    }
    for c in &a.zenoh.connect {
        sim_args.extend(["--connect".to_string(), c.clone()]);
    }
    let mut common_args = Vec::new();
    if let Some(f) = &a.zenoh.zenoh_config {
        common_args.extend(["--zenoh-config".to_string(), f.display().to_string()]);
    }
    let opts = RunOptions {
        record: a
            .record
            .unwrap_or_else(|| PathBuf::from(format!("runs/{session}.mcap"))),
        scenario: a.scenario,
        policy: a.policy,
        seed: a.seed,
        mode: a.mode,
        session,
        launch: a.launch,
        endpoint,
        sim_args,
        policy_args: vec![],
        common_args,
        timeout: Duration::from_secs_f64(a.timeout),
        bin_dir: bin_dir()?,
        view: a.view,
    };
    if let Some(port) = a.view {
        eprintln!(
            "mineloop: live view: open ws://127.0.0.1:{port} in the Foxglove app (Open connection); the episode starts once the viewer is up"
        );
    }
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;
    let report = run(&opts, stop)?;
    print_report(&report);
    Ok(())
}
