//! `mineloop-recorder`: records a MineLoop session to MCAP (`record`),
//! serves it live to Foxglove (`view`), and summarises (`info`) and repairs
//! (`recover`) recordings.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use mineloop_protocol::ZenohArgs;
use mineloop_recorder::live::{ViewArgs, view_command};
use mineloop_recorder::{RecordOptions, info, record, recover};

/// Records a MineLoop session to MCAP, and inspects recordings.
#[derive(Debug, Parser)]
#[command(name = "mineloop-recorder", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Record every key of a session (`mineloop/<session>/**`) to an MCAP file.
    ///
    /// Stops on SIGINT/SIGTERM, after --max-duration, or with
    /// --until-episode-end once the episode's final status is recorded; the
    /// file is finished (valid MCAP) in every case.
    Record(RecordArgs),
    /// Serve a session live to the Foxglove app over its WebSocket protocol
    /// (open ws://HOST:PORT in Foxglove), with the topics and schemas of a
    /// recording.
    View(ViewArgs),
    /// Copy the readable part of a damaged recording (e.g. its recorder was
    /// killed) into a new, complete MCAP file.
    Recover {
        /// The damaged recording.
        #[arg(value_name = "FILE.mcap")]
        file: PathBuf,
        /// The recovered file to write.
        #[arg(short = 'o', long = "out", value_name = "OUT.mcap")]
        out: PathBuf,
    },
    /// Print the channels, schemas, message counts and time range of a recording.
    Info {
        /// The MCAP file.
        #[arg(value_name = "FILE.mcap")]
        file: PathBuf,
    },
}

#[derive(Debug, clap::Args)]
struct RecordArgs {
    /// Session id to record (1-64 characters of [A-Za-z0-9_-]).
    #[arg(long, value_name = "ID")]
    session: String,
    /// MCAP file to write; missing parent directories are created.
    #[arg(long, value_name = "FILE.mcap")]
    out: PathBuf,
    /// Stop once an EpisodeStatus with state FINISHED has been recorded.
    #[arg(long)]
    until_episode_end: bool,
    /// Stop after this many seconds of wall-clock time.
    #[arg(long, value_name = "SECS", value_parser = parse_secs)]
    max_duration: Option<Duration>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn parse_secs(s: &str) -> Result<Duration, String> {
    let secs: f64 = s
        .parse()
        .map_err(|_| format!("{s:?} is not a number of seconds"))?;
    if secs <= 0.0 {
        return Err(format!("{s:?} must be a positive number of seconds"));
    }
    Duration::try_from_secs_f64(secs).map_err(|e| format!("{s:?}: {e}"))
}

/// Sets `stop` on SIGINT and SIGTERM. Repeated signals do not abort: a
/// terminal's Ctrl-C reaches the whole process group while a launcher may
/// forward its own, and the file must still be finished.
fn install_signal_handlers(stop: &Arc<AtomicBool>) -> anyhow::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    for sig in [SIGINT, SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(stop))
            .with_context(|| format!("installing the handler for signal {sig}"))?;
    }
    Ok(())
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Record(args) => {
            let stop = Arc::new(AtomicBool::new(false));
            install_signal_handlers(&stop)?;
            let opts = RecordOptions {
                session: args.session,
                out: args.out,
                zenoh: args.zenoh,
                until_episode_end: args.until_episode_end,
                max_duration: args.max_duration,
            };
            let summary = record(&opts, stop).context("recording failed")?;
            println!(
                "recorded {} messages on {} channels to {}",
                summary.messages,
                summary.channels,
                summary.path.display()
            );
        }
        Command::View(args) => {
            let stop = Arc::new(AtomicBool::new(false));
            install_signal_handlers(&stop)?;
            view_command(&args, &stop).context("live view failed")?;
        }
        Command::Recover { file, out } => {
            print!("{}", recover(&file, &out)?);
        }
        Command::Info { file } => {
            let log = info(&file)?;
            print!("{log}");
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    mineloop_protocol::init_logging("warn");
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mineloop-recorder: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
