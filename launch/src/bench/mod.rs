//! The MineLoop closed-loop benchmark: the versioned route set, scoring an
//! episode from its log (Driving Score, infractions), the runner that
//! spreads routes over worker processes, and the report.

pub mod report;
pub mod routes;
pub mod runner;
pub mod score;

pub use score::{EpisodeScore, InfractionKind, score, trace_of_log};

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
