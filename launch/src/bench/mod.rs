//! The MineLoop closed-loop benchmark: the versioned route set, scoring an
//! episode from its log (Driving Score, infractions), the runner that
//! spreads routes over worker processes, and the report.

pub mod report;
pub mod routes;
pub mod runner;
pub mod score;

pub use score::{EpisodeScore, InfractionKind, score, trace_of_log};

/// One recorded scene of a collection.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CollectedScene {
    /// Route id (the scene's name).
    pub id: String,
    /// Task.
    pub task: String,
    /// Weather.
    pub weather: String,
    /// Map seed.
    pub seed: u64,
    /// The log.
    pub log: std::path::PathBuf,
    /// Ticks recorded (10 Hz frames).
    pub frames: u64,
    /// Keyframes (2 Hz, every 5th tick, with occupancy).
    pub keyframes: u64,
    /// The expert passed the route with no infraction.
    pub success: bool,
    /// Its Driving Score.
    pub driving_score: f64,
}

/// `collection.json`: the scenes of a collection and their totals.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CollectionSummary {
    /// Route set version.
    pub route_set: String,
    /// Split.
    pub split: String,
    /// Scenes, in route-set order.
    pub scenes: Vec<CollectedScene>,
    /// Frames in all.
    pub frames: u64,
    /// Keyframes in all.
    pub keyframes: u64,
    /// Bytes of logs on disk.
    pub bytes: u64,
    /// Mean Driving Score of the expert.
    pub mean_driving_score: f64,
}

/// The summary of a finished collection.
pub fn collection_summary(
    route_set: &str,
    split: &str,
    outcome: &runner::BenchOutcome,
) -> CollectionSummary {
    let scenes: Vec<CollectedScene> = outcome
        .results
        .iter()
        .filter(|r| r.score.is_some())
        .map(|r| {
            let sim = r.score.as_ref().map_or(0.0, |s| s.sim_time_s);
            // Ticks 0..=T at 10 Hz; keyframes on every KEYFRAME_EVERY-th.
            let frames = (sim / 0.1).round() as u64 + 1;
            CollectedScene {
                id: r.id.clone(),
                task: r.task.clone(),
                weather: r.weather.clone(),
                seed: r.seed,
                log: r.log.clone(),
                frames,
                keyframes: frames.div_ceil(mineloop_sim::sim::KEYFRAME_EVERY),
                success: r.success,
                driving_score: r.driving_score,
            }
        })
        .collect();
    let n = scenes.len().max(1) as f64;
    CollectionSummary {
        route_set: route_set.to_string(),
        split: split.to_string(),
        frames: scenes.iter().map(|s| s.frames).sum(),
        keyframes: scenes.iter().map(|s| s.keyframes).sum(),
        bytes: scenes
            .iter()
            .filter_map(|s| std::fs::metadata(&s.log).ok())
            .map(|m| m.len())
            .sum(),
        mean_driving_score: scenes.iter().map(|s| s.driving_score).sum::<f64>() / n,
        scenes,
    }
}

/// A person-readable summary of one episode's score.
pub fn describe(s: &EpisodeScore) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(out, "  termination       {}", s.termination);
    let _ = writeln!(out, "  route completion  {:.1} %", s.route_completion);
    let _ = writeln!(out, "  infraction factor {:.3}", s.infraction_penalty);
    let _ = writeln!(out, "  driving score     {:.1}", s.driving_score);
    let _ = writeln!(
        out,
        "  success           {}",
        if s.success { "yes" } else { "no" }
    );
    let _ = writeln!(
        out,
        "  efficiency        {:.2} of the speed limit",
        s.efficiency
    );
    let _ = writeln!(
        out,
        "  comfort           max jerk {:.2} m/s^3, max lateral {:.2} m/s^2",
        s.max_jerk, s.max_lateral_accel
    );
    match s.min_ttc_s {
        Some(t) => {
            let _ = writeln!(out, "  min TTC           {t:.2} s");
        }
        None => {
            let _ = writeln!(out, "  min TTC           none (nothing closing in)");
        }
    }
    for i in &s.infractions {
        let _ = writeln!(
            out,
            "  ! {:<18} t = {:>6.1} s  tick {:>5}  at ({:.0}, {:.0})  x{:.2}  {}",
            i.kind.name(),
            i.t_s,
            i.tick,
            i.x,
            i.y,
            i.kind.penalty(),
            i.detail
        );
    }
    out
}
