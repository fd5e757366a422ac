//! `mineloop-perf`: MineLoop's benchmark program. Build it in release:
//! `cargo run --release -p mineloop-launch --bin mineloop-perf`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use mineloop_launch::perf::{
    headless_speed, lockstep_payload_sizes, lockstep_round_trips, median_p99, pong, raw_ping_pong,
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
    let (ls, sim_s, wall_s) = lockstep_round_trips(&bin_dir, &["--no-lidar"])?;
    let (lm, lp) = median_p99(&ls);
    println!(
        "| lockstep tick, LiDAR off (sim + policy processes) | {} | {lm:.1} | {lp:.1} |",
        ls.len()
    );
    let (ls2, sim2, wall2) = lockstep_round_trips(&bin_dir, &[])?;
    let (lm2, lp2) = median_p99(&ls2);
    // With LiDAR on, each tick's stepping leaves the policy idle for tens of
    // milliseconds; the fair baseline idles as long between pings.
    let gap = Duration::from_secs_f64((wall2 / ls2.len().max(1) as f64 - lm2 * 1e-6).max(0.0));
    let raw_gap = raw_ping_pong(&bin_dir, req, resp, (samples / 5).max(50), gap)?;
    let (gm, gp) = median_p99(&raw_gap);
    println!(
        "| raw Zenoh ping-pong, same sizes, {:.0} ms idle between pings | {} | {gm:.1} | {gp:.1} |",
        gap.as_secs_f64() * 1e3,
        raw_gap.len()
    );
    println!(
        "| lockstep tick, default LiDAR (128 x 256) | {} | {lm2:.1} | {lp2:.1} |",
        ls2.len()
    );
    println!();
    println!(
        "ratio lockstep / raw (median): {:.2} with LiDAR off (vs back-to-back ping-pong), {:.2} with LiDAR on (vs ping-pong with the same idle gap); target <= 1.5",
        lm / rm,
        lm2 / gm
    );
    println!();
    println!("## Simulation speed (simulated s per wall s)");
    println!();
    println!("| setup | sim s / wall s | rays / s |");
    println!("| --- | ---: | ---: |");
    println!(
        "| closed loop over Zenoh, LiDAR off | {:.1} | - |",
        sim_s / wall_s
    );
    println!(
        "| closed loop over Zenoh, default LiDAR (128 x 256) | {:.1} | - |",
        sim2 / wall2
    );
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
    Ok(())
}
