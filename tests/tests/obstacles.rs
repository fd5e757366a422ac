//! The newer static obstacles as a user meets them: `mineloop scenario
//! sweep --obstacle fallen-material,wheel-loader` writes the variants, the
//! expert passes each through the oncoming lane with DS 100, and the route
//! follower, which does not look, runs into each and is charged for the
//! right kind of collision.

use std::process::Command;
use std::time::Duration;

use mineloop_tests::{Run, bin, infraction_kinds, score_log, stdout_of_success, unique_session};

#[test]
fn the_expert_passes_fallen_material_and_a_wheel_loader_and_the_route_follower_hits_them() {
    let dir = std::env::temp_dir().join(unique_session("obstacles"));
    let out = Command::new(bin("mineloop"))
        .args([
            "scenario",
            "sweep",
            "--base",
            "haul-road-short",
            "--weather",
            "clear",
            "--density",
            "0",
            "--obstacle",
            "fallen-material,wheel-loader",
            "--out",
        ])
        .arg(&dir)
        .output()
        .expect("mineloop scenario sweep");
    stdout_of_success(&out);
    for (obstacle, infraction) in [
        ("fallen-material", "collision-static"),
        ("wheel-loader", "collision-vehicle"),
    ] {
        let file = dir.join(format!("haul-road-short-clear-d0-{obstacle}.toml"));
        let file = file.display().to_string();
        let run = Run::expert_completes(&format!("{obstacle}-expert"), &file);
        // The obstacle is ground truth like any other.
        let kind = mineloop_recorder::read_messages(&run.log)
            .expect("log")
            .iter()
            .find(|m| m.topic == "/gt/agents")
            .map(|m| {
                let a: mineloop_protocol::v1::AgentStates =
                    mineloop_protocol::decode(&m.data).expect("agents");
                a.agents
                    .iter()
                    .map(|a| a.kind().as_str_name().to_string())
                    .collect::<Vec<_>>()
            })
            .expect("agents");
        let want = format!("AGENT_KIND_{}", obstacle.replace('-', "_").to_uppercase());
        assert!(kind.contains(&want), "{want} not in {kind:?}");

        let mut run = Run::start(
            &format!("{obstacle}-follower"),
            &["--scenario", &file, "--no-lidar"],
        );
        run.finish(Duration::from_secs(300));
        let s = score_log(&run.log);
        assert!(
            infraction_kinds(&s).contains(&infraction.to_string()),
            "{obstacle}: {s}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
