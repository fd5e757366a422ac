//! `mineloop-perf`: MineLoop's benchmark program. Build it in release:
//! `cargo run --release -p mineloop-launch --bin mineloop-perf`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use mineloop_launch::perf::{
    camera_speed, headless_speed, lockstep_payload_sizes, lockstep_round_trips, median_p99, pong,
    raw_ping_pong, raycast_comparison, suite_speed, weather_returns, world_speed,
};

/// Measures the lockstep round trip against raw Zenoh and the simulation speed.
#[derive(Parser, Debug)]
#[command(name = "mineloop-perf", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Cmd>,
    /// Ping-pong samples for the raw Zenoh baseline.
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// Simulated seconds per headless speed measurement.
    #[arg(long, default_value_t = 30.0)]
    seconds: f64,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Only the world-speed table (traffic, sensors off).
    World {
        /// Only this many agents asked (default: 0, 20, 50 and 100).
        #[arg(long)]
        agents: Option<usize>,
    },
    /// Only the sensor tables: the full suite (four OS2-128, six cameras)
    /// on one and two threads, the cameras alone, and what the LiDARs return
    /// in each weather.
    Sensors,
    /// Only the full-suite speed table (LiDARs, then LiDARs and cameras,
    /// on one and two threads).
    Suite,
    /// Only the cameras-alone table.
    Cameras,
    /// Only the occupancy ground-truth table (default scenario and the
    /// full sensor suite).
    Occupancy,
    /// Only the maps table: region lookups (banded index against testing
    /// every polygon) and reading a map (against generating the same world
    /// and a raw read of its files).
    Maps,
    /// The answering side of the raw ping-pong (started by the benchmark).
    Pong {
        /// Session id.
        #[arg(long)]
        session: String,
        /// Endpoint of the pinging router.
        #[arg(long)]
        connect: String,
        /// Reply size in bytes.
        #[arg(long)]
        size: usize,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.command {
        Some(Cmd::Pong {
            session,
            connect,
            size,
        }) => pong(&session, &connect, size),
        Some(Cmd::World { agents }) => world_table(cli.seconds, agents),
        Some(Cmd::Sensors) => lidar_tables(cli.seconds),
        Some(Cmd::Suite) => suite_table(cli.seconds),
        Some(Cmd::Cameras) => camera_table(),
        Some(Cmd::Occupancy) => occupancy_table(),
        Some(Cmd::Maps) => maps_table(),
        None => bench(cli.samples, cli.seconds),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mineloop-perf: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn bench(samples: usize, seconds: f64) -> anyhow::Result<()> {
    let bin_dir: PathBuf = std::env::current_exe()?
        .parent()
        .map(PathBuf::from)
        .unwrap_or_default();
    let (req, resp) = lockstep_payload_sizes()?;
    println!(
        "# MineLoop benchmark ({} cores)",
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(0)
    );
    println!();
    println!(
        "## Control round trip per tick, lockstep (bundle {req} B out, control {resp} B back)"
    );
    println!();
    println!("| what | samples | median (us) | p99 (us) |");
    println!("| --- | ---: | ---: | ---: |");
    let raw = raw_ping_pong(&bin_dir, req, resp, samples, Duration::ZERO)?;
    let (rm, rp) = median_p99(&raw);
    println!(
        "| raw Zenoh ping-pong, same sizes, same topology, back to back | {} | {rm:.1} | {rp:.1} |",
        raw.len()
    );
    // Each baseline idles between pings as long as the simulator steps
    // between ticks, since a process woken after idling answers more slowly.
    let idle = |rtts: &[f64], wall_s: f64, median_us: f64| {
        Duration::from_secs_f64((wall_s / rtts.len().max(1) as f64 - median_us * 1e-6).max(0.0))
    };
    let mut ratios = Vec::new();
    let mut speeds = Vec::new();
    for (label, extra) in [
        ("LiDAR off", &["--no-lidar"][..]),
        ("default LiDAR (128 x 256)", &[][..]),
    ] {
        let (ls, sim_s, wall) = lockstep_round_trips(&bin_dir, extra)?;
        speeds.push((label, sim_s / wall));
        let (lm, lp) = median_p99(&ls);
        let gap = idle(&ls, wall, lm);
        let n = if gap > Duration::from_millis(5) {
            (samples / 5).max(50)
        } else {
            samples
        };
        let base = raw_ping_pong(&bin_dir, req, resp, n, gap)?;
        let (bm, bp) = median_p99(&base);
        println!(
            "| raw Zenoh ping-pong, same sizes, {:.2} ms idle between pings | {} | {bm:.1} | {bp:.1} |",
            gap.as_secs_f64() * 1e3,
            base.len()
        );
        println!(
            "| lockstep tick, {label} (sim + policy processes) | {} | {lm:.1} | {lp:.1} |",
            ls.len()
        );
        ratios.push(format!("{:.2} ({label})", lm / bm));
    }
    println!();
    println!(
        "ratio lockstep / raw ping-pong with the same idle time (median): {}; target <= 1.5",
        ratios.join(", ")
    );
    println!();
    println!("## Terrain ray casting, OS2-128 pattern (128 x 1024) from the roof mount, one core");
    println!();
    let (parry, ours, hits, diff, mismatched) = raycast_comparison(5)?;
    println!("| caster | rays / s |");
    println!("| --- | ---: |");
    println!(
        "| parry 0.31 HeightField via rapier's query pipeline (baseline) | {:.2} M |",
        parry / 1e6
    );
    println!("| MineLoop max-height pyramid | {:.2} M |", ours / 1e6);
    println!();
    println!(
        "speed-up {:.1}x; {hits} hits, largest distance difference {diff:.4} m, {mismatched} rays hit by one caster only",
        ours / parry
    );
    println!();
    println!("## Simulation speed (simulated s per wall s)");
    println!();
    println!("| setup | sim s / wall s | rays / s |");
    println!("| --- | ---: | ---: |");
    for (label, speed) in &speeds {
        println!("| closed loop over Zenoh, {label} | {speed:.1} | - |");
    }
    for (label, lidar) in [
        ("headless, LiDAR off", None),
        ("headless, default LiDAR (128 x 256)", Some((128, 256))),
        ("headless, OS2-128 full (128 x 1024)", Some((128, 1024))),
    ] {
        let (speed, rays) = headless_speed(lidar, seconds)?;
        let rays = if lidar.is_some() {
            format!("{:.2} M", rays / 1e6)
        } else {
            "-".into()
        };
        println!("| {label} | {speed:.1} | {rays} |");
    }
    world_table(seconds, None)?;
    lidar_tables(seconds)
}

/// The occupancy table: cost per keyframe, median of 20 keyframes.
fn occupancy_table() -> anyhow::Result<()> {
    println!(
        "## Occupancy ground truth per keyframe (0.5 m voxels, 100 x 100 x 20 m; median of 20 keyframes)"
    );
    println!();
    println!(
        "| scenario | threads | voxels | rays | geometry ms | naive ms | vs naive | trace ms | M rays/s | camera rays | camera ms | encode ms | message MB |"
    );
    println!(
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    for (scn, threads) in [
        ("haul-road-short", 1),
        ("haul-road-full-suite", 1),
        ("haul-road-full-suite", 2),
    ] {
        let c = mineloop_launch::perf::occupancy_cost(scn, 20, threads)?;
        println!(
            "| {scn} | {threads} | {} | {} | {:.1} | {:.1} | {:.1}x | {:.1} | {:.2} | {} | {:.1} | {:.1} | {:.2} |",
            c.voxels,
            c.rays,
            c.geometry_ms,
            c.naive_ms,
            c.naive_ms / c.geometry_ms.max(1e-9),
            c.trace_ms,
            c.rays as f64 / (c.trace_ms.max(1e-9) * 1e3),
            c.camera_rays,
            c.camera_ms,
            c.encode_ms,
            c.bytes as f64 / 1e6
        );
    }
    Ok(())
}

/// The world-speed table: 0, 20, 50 and 100 agents (or only `only`), median of 3 runs each,
/// on the plain road and with bays at both ends (the load-haul-dump cycle).
fn world_table(seconds: f64, only: Option<usize>) -> anyhow::Result<()> {
    println!();
    println!(
        "## World speed with traffic (3 km two-lane road, ego parked, sensors off, one core; median of 3)"
    );
    println!();
    println!(
        "| agents asked | placed | mean on road | sim s / wall s | vs no agents | baseline: far machines at the physics rate | vs baseline | with bays: placed | sim s / wall s |"
    );
    println!("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    let mut base = None;
    let counts = match only {
        Some(n) => vec![n],
        None => vec![0usize, 20, 50, 100],
    };
    for n in counts {
        let run = |bays: bool, full: bool| -> anyhow::Result<(f64, usize, f64)> {
            let mut runs = Vec::new();
            let (mut placed, mut on) = (0, 0.0);
            for _ in 0..3 {
                let (speed, p, o) = world_speed(n, seconds, bays, full)?;
                runs.push(speed);
                (placed, on) = (p, o);
            }
            Ok((median_p99(&runs).0, placed, on))
        };
        let (speed, placed, on) = run(false, false)?;
        let (full_speed, ..) = run(false, true)?;
        let (cycle_speed, cycle_placed, _) = run(true, false)?;
        let b = *base.get_or_insert(speed);
        println!(
            "| {n} | {placed} | {on:.1} | {speed:.0} | {:.2} | {full_speed:.0} | {:.2} | {cycle_placed} | {cycle_speed:.0} |",
            speed / b,
            speed / full_speed
        );
    }
    Ok(())
}

/// Median of `runs` timings of `f`, in seconds.
fn median_secs(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let start = std::time::Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// Region lookups and map reading, on the default scenario with a work
/// zone (median of 5).
fn maps_table() -> anyhow::Result<()> {
    use mineloop_sim::scenario::WorkZoneSpec;
    let mut scn = mineloop_sim::Scenario::load(mineloop_sim::DEFAULT_SCENARIO)?;
    scn.work_zone.push(WorkZoneSpec {
        s_m: 200.0,
        length_m: 60.0,
    });
    let world = mineloop_sim::world::generate(&scn, scn.seed)?;
    let regions = &world.regions;
    let t = &world.terrain;
    // Points over the terrain, on a fixed low-discrepancy sequence.
    let n = 1_000_000usize;
    let pts: Vec<(f64, f64)> = (0..n)
        .map(|i| {
            let (u, v) = ((i as f64 * 0.618_034) % 1.0, (i as f64 * 0.754_878) % 1.0);
            (t.x0 + u * t.size(), t.y0 + v * t.size())
        })
        .collect();
    let mut hits = 0usize;
    let banded = median_secs(5, || {
        hits = pts
            .iter()
            .filter(|&&(x, y)| regions.at(x, y).is_some())
            .count();
    });
    let mut naive_hits = 0usize;
    let naive = median_secs(5, || {
        naive_hits = pts
            .iter()
            .filter(|&&(x, y)| {
                regions
                    .all()
                    .iter()
                    .filter(|r| r.contains(x, y))
                    .max_by_key(|r| r.kind.priority())
                    .is_some()
            })
            .count();
    });
    anyhow::ensure!(
        hits == naive_hits,
        "the two lookups disagree: {hits} vs {naive_hits}"
    );
    let vertices: usize = regions
        .all()
        .iter()
        .map(|r| r.rings.iter().map(Vec::len).sum::<usize>())
        .sum();
    println!();
    println!(
        "## Maps (default scenario with a work zone: {} regions, {vertices} vertices; median of 5)",
        regions.all().len()
    );
    println!();
    println!("| step | time | per item | vs baseline |");
    println!("| --- | ---: | ---: | ---: |");
    println!(
        "| region lookup, banded index ({n} points, {hits} in a region) | {:.1} ms | {:.0} ns | {:.0}x faster |",
        banded * 1e3,
        banded / n as f64 * 1e9,
        naive / banded
    );
    println!(
        "| baseline: test every polygon | {:.1} ms | {:.0} ns | 1 |",
        naive * 1e3,
        naive / n as f64 * 1e9
    );
    let dir = std::env::temp_dir().join(format!("mineloop-perf-map-{}", std::process::id()));
    let png = mineloop_sim::mapfile::DemFormat::Png;
    let scenario = mineloop_sim::mapfile::export(&scn, scn.seed, &dir, png)?;
    let on_map = mineloop_sim::Scenario::from_file(&scenario)?;
    let files = ["map.toml", "dem.png", "regions.geojson"];
    let bytes: u64 = files
        .iter()
        .map(|f| std::fs::metadata(dir.join(f)).map_or(0, |m| m.len()))
        .sum();
    let raw = median_secs(5, || {
        for f in files {
            let _ = std::hint::black_box(std::fs::read(dir.join(f)));
        }
    });
    let read = median_secs(5, || {
        let _ = std::hint::black_box(mineloop_sim::world::generate(&on_map, on_map.seed));
    });
    let generate = median_secs(5, || {
        let _ = std::hint::black_box(mineloop_sim::world::generate(&scn, scn.seed));
    });
    let write = median_secs(5, || {
        let _ = std::hint::black_box(mineloop_sim::mapfile::export(&scn, scn.seed, &dir, png));
    });
    let tif_dir = dir.join("geotiff");
    let tif = mineloop_sim::mapfile::DemFormat::GeoTiff;
    let tif_scenario = mineloop_sim::mapfile::export(&scn, scn.seed, &tif_dir, tif)?;
    let on_tif = mineloop_sim::Scenario::from_file(&tif_scenario)?;
    let tif_bytes = std::fs::metadata(tif_dir.join("dem.tif")).map_or(0, |m| m.len());
    let read_tif = median_secs(5, || {
        let _ = std::hint::black_box(mineloop_sim::world::generate(&on_tif, on_tif.seed));
    });
    println!(
        "| read the map and build its world ({} nodes, {:.0} KB of files) | {:.0} ms | | {:.2} of generating it |",
        t.n * t.n,
        bytes as f64 / 1e3,
        read * 1e3,
        read / generate
    );
    println!(
        "| the same with a float32 GeoTIFF DEM ({:.0} KB, Deflate) | {:.0} ms | | {:.2} of generating it |",
        tif_bytes as f64 / 1e3,
        read_tif * 1e3,
        read_tif / generate
    );
    println!(
        "| baseline: generate the same world | {:.0} ms | | 1 |",
        generate * 1e3
    );
    println!(
        "| baseline: raw read of the map's files | {:.2} ms | | |",
        raw * 1e3
    );
    println!(
        "| export (generate, then write the map and scenario) | {:.0} ms | | |",
        write * 1e3
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// The LiDAR suite's speed on 1 and 2 threads (median of 3), and its
/// returns per weather.
fn lidar_tables(seconds: f64) -> anyhow::Result<()> {
    suite_table(seconds)?;
    camera_table()?;
    weather_table()
}

/// The full suite's speed on 1 and 2 threads, LiDARs alone and with the
/// cameras (median of 3).
fn suite_table(seconds: f64) -> anyhow::Result<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!();
    println!(
        "## Full sensor suite: 4 x OS2-128 (128 x 1024, 10 Hz) + 6 cameras (1920 x 1080, 2 Hz, JPEG), headless closed loop, median of 3"
    );
    println!();
    println!("| sensors | threads | sim s / wall s | M rays / s | vs 1 thread |");
    println!("| --- | ---: | ---: | ---: | ---: |");
    for (label, cameras) in [("LiDARs only", false), ("LiDARs and cameras", true)] {
        let mut one = None;
        for threads in [1, cores.max(2)] {
            let mut speeds = Vec::new();
            let mut rays = Vec::new();
            for _ in 0..3 {
                let (s, r) = suite_speed("haul-road-full-suite", threads, seconds, cameras)?;
                speeds.push(s);
                rays.push(r);
            }
            let (s, _) = median_p99(&speeds);
            let (r, _) = median_p99(&rays);
            let base = *one.get_or_insert(r);
            println!(
                "| {label} | {threads} | {s:.2} | {:.2} | {:.2} |",
                r / 1e6,
                r / base
            );
        }
    }
    Ok(())
}

/// The six cameras alone on 1 and 2 threads (median of 3).
fn camera_table() -> anyhow::Result<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!();
    println!(
        "## Cameras alone: 6 x 1920 x 1080 at the route start, median of 3 runs of 4 frame sets"
    );
    println!();
    println!(
        "| threads | M pixels / s (render) | vs 1 thread | render + JPEG per set (ms) | JPEG per set (KB) |"
    );
    println!("| ---: | ---: | ---: | ---: | ---: |");
    let mut one = None;
    for threads in [1, cores.max(2)] {
        let mut runs = Vec::new();
        let (mut enc, mut kb) = (0.0, 0);
        for _ in 0..3 {
            let (r, e, b) = camera_speed("haul-road-full-suite", threads, 4)?;
            runs.push(r);
            (enc, kb) = (e, b / 1024);
        }
        let (r, _) = median_p99(&runs);
        let base = *one.get_or_insert(r);
        println!(
            "| {threads} | {:.1} | {:.2} | {enc:.0} | {kb} |",
            r / 1e6,
            r / base
        );
    }
    Ok(())
}

/// What the four LiDARs return in each weather.
fn weather_table() -> anyhow::Result<()> {
    use mineloop_sim::weather::{WeatherKind, WeatherSpec};
    println!();
    println!("## Full LiDAR suite returns by weather (one sweep of all four at the route start)");
    println!();
    println!(
        "| weather | intensity | visibility (m) | points | nearer than 10 m | farther than 50 m |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: |");
    for (kind, intensity) in [
        (WeatherKind::Clear, 0.0),
        (WeatherKind::Rain, 0.5),
        (WeatherKind::Rain, 1.0),
        (WeatherKind::Fog, 0.3),
        (WeatherKind::Fog, 0.6),
        (WeatherKind::Fog, 1.0),
        (WeatherKind::Dust, 0.3),
        (WeatherKind::Dust, 0.6),
        (WeatherKind::Dust, 1.0),
    ] {
        let w = WeatherSpec { kind, intensity };
        let (all, near, far) = weather_returns("haul-road-full-suite", w)?;
        let vis = w.visibility_m();
        let vis = if vis.is_finite() {
            format!("{vis:.0}")
        } else {
            "-".into()
        };
        println!("| {kind:?} | {intensity:.1} | {vis} | {all} | {near} | {far} |");
    }
    Ok(())
}
