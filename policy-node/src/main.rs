//! `mineloop-policy`: hosts a MineLoop policy as a Zenoh process.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use clap::Parser;
use mineloop_policy::{NodeOptions, POLICIES, make_policy, run_node};
use mineloop_protocol::ZenohArgs;

/// Runs a driving policy against a MineLoop simulator over Zenoh.
#[derive(Parser, Debug)]
#[command(name = "mineloop-policy", version, about)]
struct Args {
    /// Policy to run.
    #[arg(long, default_value = "route-follower")]
    policy: String,
    /// Session id of the simulator to drive.
    #[arg(long, default_value = "default")]
    session: String,
    /// With `--policy scripted`: the `ControlScript` file to play back first.
    #[arg(long)]
    script: Option<std::path::PathBuf>,
    /// With `--policy scripted`: the policy that takes over after the script.
    #[arg(long, default_value = "route-follower")]
    then: String,
    /// Seconds to wait for the simulator's route.
    #[arg(long, default_value_t = 60.0)]
    startup_timeout: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> ExitCode {
    mineloop_protocol::init_logging("info,zenoh=warn");
    let args = Args::parse();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mineloop-policy: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let mut policy: Box<dyn mineloop_policy::Policy> = if args.policy == "scripted" {
        let Some(path) = &args.script else {
            anyhow::bail!("--policy scripted needs --script FILE");
        };
        let Some(then) = make_policy(&args.then) else {
            anyhow::bail!(
                "--then: unknown policy {:?} (available: {})",
                args.then,
                POLICIES.join(", ")
            );
        };
        Box::new(mineloop_policy::Scripted::new(
            mineloop_policy::Scripted::load(path)?,
            then,
        ))
    } else {
        match make_policy(&args.policy) {
            Some(p) => p,
            None => anyhow::bail!(
                "--policy: unknown policy {:?} (available: {}, scripted)",
                args.policy,
                POLICIES.join(", ")
            ),
        }
    };
    anyhow::ensure!(
        args.startup_timeout.is_finite() && args.startup_timeout > 0.0,
        "--startup-timeout must be a positive number of seconds"
    );
    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone())?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, stop.clone())?;
    let opts = NodeOptions {
        session: args.session,
        zenoh: args.zenoh,
        startup_timeout: Duration::from_secs_f64(args.startup_timeout),
    };
    let summary = run_node(policy.as_mut(), &opts, stop)?;
    eprintln!(
        "mineloop-policy: sent {} controls; episode ended: {:?}",
        summary.controls, summary.termination
    );
    Ok(())
}
