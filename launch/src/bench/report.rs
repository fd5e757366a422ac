//! The benchmark's outputs: `results.json` (a `driving_score` for every
//! route, and the totals), `report.md` (per-task and per-weather tables,
//! infraction counts, the failed routes and their events) and PNG plots
//! (score by task and weather; a bird's-eye view of each failed route with
//! its trajectory and the infractions ringed).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::runner::{BenchOutcome, RouteResult, group};
use super::score::InfractionKind;
use crate::plot::Image;

/// Aggregates over a group of routes.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Totals {
    /// Routes.
    pub routes: usize,
    /// Mean Driving Score.
    pub driving_score: f64,
    /// Share of routes completed with no infraction, in time (percent).
    pub success_rate: f64,
    /// Mean route completion (percent).
    pub route_completion: f64,
    /// Mean infraction factor.
    pub infraction_penalty: f64,
    /// Routes that could not be run at all.
    pub not_run: usize,
}

/// Totals of `rs`.
pub fn totals(rs: &[&RouteResult]) -> Totals {
    let n = rs.len().max(1) as f64;
    Totals {
        routes: rs.len(),
        driving_score: rs.iter().map(|r| r.driving_score).sum::<f64>() / n,
        success_rate: 100.0 * rs.iter().filter(|r| r.success).count() as f64 / n,
        route_completion: rs.iter().map(|r| r.route_completion).sum::<f64>() / n,
        infraction_penalty: rs
            .iter()
            .map(|r| r.score.as_ref().map_or(0.0, |s| s.infraction_penalty))
            .sum::<f64>()
            / n,
        not_run: rs.iter().filter(|r| r.score.is_none()).count(),
    }
}

#[derive(Serialize)]
struct ResultsFile<'a> {
    route_set: &'a str,
    policy: &'a str,
    split: &'a str,
    totals: Totals,
    per_task: BTreeMap<String, Totals>,
    per_weather: BTreeMap<String, Totals>,
    infractions: BTreeMap<String, usize>,
    wall_s: f64,
    reassigned: usize,
    duplicates_dropped: usize,
    resumed_from_journal: usize,
    routes: &'a [RouteResult],
}

fn infraction_counts(results: &[RouteResult]) -> BTreeMap<String, usize> {
    let mut m: BTreeMap<String, usize> =
        InfractionKind::ALL.iter().map(|k| (k.name(), 0)).collect();
    for r in results {
        for i in r.score.iter().flat_map(|s| &s.infractions) {
            *m.entry(i.kind.name()).or_default() += 1;
        }
    }
    m
}

/// Writes `results.json`, `report.md` and `plots/` into `out`; returns the
/// files written.
pub fn write_reports(
    out: &Path,
    route_set: &str,
    policy: &str,
    split: &str,
    outcome: &BenchOutcome,
) -> Result<Vec<PathBuf>, String> {
    let results = &outcome.results;
    let all: Vec<&RouteResult> = results.iter().collect();
    let by_task: BTreeMap<String, Totals> = group(results, |r| r.task.clone())
        .into_iter()
        .map(|(k, v)| (k, totals(&v)))
        .collect();
    let by_weather: BTreeMap<String, Totals> = group(results, |r| weather_kind(&r.weather))
        .into_iter()
        .map(|(k, v)| (k, totals(&v)))
        .collect();
    let file = ResultsFile {
        route_set,
        policy,
        split,
        totals: totals(&all),
        per_task: by_task.clone(),
        per_weather: by_weather.clone(),
        infractions: infraction_counts(results),
        wall_s: outcome.wall_s,
        reassigned: outcome.reassigned,
        duplicates_dropped: outcome.duplicates,
        resumed_from_journal: outcome.resumed,
        routes: results,
    };
    let mut written = Vec::new();
    let write = |path: PathBuf, bytes: &[u8], written: &mut Vec<PathBuf>| -> Result<(), String> {
        // Write then rename: a reader never sees half a report.
        let tmp = path.with_extension("partial");
        std::fs::write(&tmp, bytes).map_err(|e| format!("{}: {e}", tmp.display()))?;
        std::fs::rename(&tmp, &path).map_err(|e| format!("{}: {e}", path.display()))?;
        written.push(path);
        Ok(())
    };
    let json = serde_json::to_vec_pretty(&file).map_err(|e| e.to_string())?;
    write(out.join("results.json"), &json, &mut written)?;

    let plots = out.join("plots");
    std::fs::create_dir_all(&plots).map_err(|e| format!("{}: {e}", plots.display()))?;
    let tasks: Vec<String> = by_task.keys().cloned().collect();
    let weathers: Vec<String> = by_weather.keys().cloned().collect();
    let grid: Vec<Vec<Option<f64>>> = tasks
        .iter()
        .map(|t| {
            weathers
                .iter()
                .map(|w| {
                    let v: Vec<&RouteResult> = results
                        .iter()
                        .filter(|r| &r.task == t && &weather_kind(&r.weather) == w)
                        .collect();
                    (!v.is_empty()).then(|| totals(&v).driving_score)
                })
                .collect()
        })
        .collect();
    let heat = plots.join("score_by_task_weather.png");
    heatmap(&tasks, &weathers, &grid, &heat)?;
    written.push(heat);
    let mut failed_pngs: BTreeMap<String, PathBuf> = BTreeMap::new();
    for r in results.iter().filter(|r| !r.success) {
        let png = plots.join("failed").join(format!("{}.png", r.id));
        match failure_view(r, &png) {
            Ok(()) => {
                failed_pngs.insert(r.id.clone(), png.clone());
                written.push(png);
            }
            Err(e) => tracing::warn!("no picture of {}: {e}", r.id),
        }
    }

    let md = markdown(
        route_set,
        policy,
        split,
        outcome,
        &by_task,
        &by_weather,
        &failed_pngs,
        out,
    );
    write(out.join("report.md"), md.as_bytes(), &mut written)?;
    Ok(written)
}

fn weather_kind(w: &str) -> String {
    w.split(':').next().unwrap_or("clear").to_string()
}

#[allow(clippy::too_many_arguments)]
fn markdown(
    route_set: &str,
    policy: &str,
    split: &str,
    outcome: &BenchOutcome,
    by_task: &BTreeMap<String, Totals>,
    by_weather: &BTreeMap<String, Totals>,
    failed_pngs: &BTreeMap<String, PathBuf>,
    out: &Path,
) -> String {
    let results = &outcome.results;
    let all: Vec<&RouteResult> = results.iter().collect();
    let t = totals(&all);
    let mut s = String::new();
    let _ = writeln!(s, "# MineLoop benchmark: {policy} on {split}\n");
    let _ = writeln!(
        s,
        "Route set `{route_set}`, {} routes, wall time {:.0} s ({} reassigned after a worker left, {} resumed from the journal).\n",
        t.routes, outcome.wall_s, outcome.reassigned, outcome.resumed
    );
    let _ = writeln!(
        s,
        "| | Driving Score | Success Rate | Route completion | Infraction factor |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|");
    let _ = writeln!(
        s,
        "| **all** | **{:.1}** | **{:.1} %** | {:.1} % | {:.3} |\n",
        t.driving_score, t.success_rate, t.route_completion, t.infraction_penalty
    );
    for (title, m) in [("task", by_task), ("weather", by_weather)] {
        let _ = writeln!(s, "## By {title}\n");
        let _ = writeln!(s, "| {title} | routes | DS | SR | RC |");
        let _ = writeln!(s, "|---|---:|---:|---:|---:|");
        for (k, v) in m {
            let _ = writeln!(
                s,
                "| {k} | {} | {:.1} | {:.1} % | {:.1} % |",
                v.routes, v.driving_score, v.success_rate, v.route_completion
            );
        }
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "![Driving Score by task and weather](plots/score_by_task_weather.png)\n"
    );
    let _ = writeln!(s, "## Infractions\n");
    let _ = writeln!(s, "| infraction | penalty | count |");
    let _ = writeln!(s, "|---|---:|---:|");
    let counts = infraction_counts(results);
    for k in InfractionKind::ALL {
        let _ = writeln!(
            s,
            "| {} | x{:.2} | {} |",
            k.name(),
            k.penalty(),
            counts[&k.name()]
        );
    }
    s.push('\n');
    let failed: Vec<&RouteResult> = results.iter().filter(|r| !r.success).collect();
    let _ = writeln!(s, "## Routes not passed ({})\n", failed.len());
    for r in failed {
        let log = r.log.strip_prefix(out).unwrap_or(&r.log);
        let ended = r
            .score
            .as_ref()
            .map_or_else(String::new, |sc| format!(", ended by {}", sc.termination));
        let _ = writeln!(
            s,
            "### {}\n\nDS {:.1}, RC {:.1} %{ended}; log `{}`\n",
            r.id,
            r.driving_score,
            r.route_completion,
            log.display()
        );
        if let Some(e) = &r.error {
            let _ = writeln!(s, "Could not be run: {e}\n");
        }
        if let Some(sc) = &r.score {
            for i in &sc.infractions {
                let _ = writeln!(
                    s,
                    "- {} at t = {:.1} s (tick {}), ({:.0}, {:.0}): {}",
                    i.kind.name(),
                    i.t_s,
                    i.tick,
                    i.x,
                    i.y,
                    i.detail
                );
            }
        }
        if let Some(png) = failed_pngs.get(&r.id) {
            let rel = png.strip_prefix(out).unwrap_or(png);
            let _ = writeln!(s, "\n![{}]({})", r.id, rel.display());
        }
        s.push('\n');
    }
    s
}

fn failure_view(r: &RouteResult, png: &Path) -> Result<(), String> {
    let (scn, seed) = crate::resim::logged_scenario(&r.log)
        .map_err(|e| e.to_string())?
        .ok_or("the log has no scenario")?;
    let world = mineloop_sim::world::generate(&scn, seed).map_err(|e| e.to_string())?;
    let agents = crate::render::footprints_in_log(&r.log).map_err(|e| e.to_string())?;
    let marks: Vec<(f64, f64)> = r
        .score
        .iter()
        .flat_map(|s| &s.infractions)
        .map(|i| (i.x, i.y))
        .collect();
    crate::render::render(&world, &agents, Some(&r.log), &marks, png).map_err(|e| e.to_string())
}

/// Red (0) through yellow (50) to green (100).
fn score_color(v: f64) -> [u8; 3] {
    let t = (v / 100.0).clamp(0.0, 1.0);
    if t < 0.5 {
        [220, (60.0 + 340.0 * t) as u8, 50]
    } else {
        [(220.0 - 340.0 * (t - 0.5)) as u8, 200, 60]
    }
}

/// The Driving Score of every task (rows) under every weather (columns).
fn heatmap(
    rows: &[String],
    cols: &[String],
    grid: &[Vec<Option<f64>>],
    path: &Path,
) -> Result<(), String> {
    let (cell_w, cell_h, left, top) = (150, 60, 260, 90);
    let w = left + cell_w * cols.len().max(1) + 20;
    let h = top + cell_h * rows.len().max(1) + 20;
    let mut img = Image::new(w, h);
    img.text(20, 20, "DRIVING SCORE BY TASK AND WEATHER", 3, [20, 20, 20]);
    for (j, c) in cols.iter().enumerate() {
        img.text(left + j * cell_w + 10, top - 30, c, 2, [40, 40, 40]);
    }
    for (i, r) in rows.iter().enumerate() {
        img.text(10, top + i * cell_h + 22, r, 2, [40, 40, 40]);
        for (j, v) in grid[i].iter().enumerate() {
            let (x, y) = (left + j * cell_w, top + i * cell_h);
            match v {
                Some(v) => {
                    img.rect(x + 2, y + 2, cell_w - 4, cell_h - 4, score_color(*v));
                    img.text(x + 40, y + 18, &format!("{v:.1}"), 3, [20, 20, 20]);
                }
                None => img.rect(x + 2, y + 2, cell_w - 4, cell_h - 4, [230, 230, 230]),
            }
        }
    }
    img.save(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::bench::runner::sample_result as r;
    use crate::plot::glyph;

    #[test]
    fn totals_average_scores_and_count_successes() {
        let rs = [
            r("a", "haul-road", "clear", 100.0, true),
            r("b", "haul-road", "dust:0.6", 60.0, false),
            r("c", "ramp-ascent", "clear", 80.0, false),
            r("d", "ramp-ascent", "clear", 100.0, true),
        ];
        let all: Vec<&RouteResult> = rs.iter().collect();
        let t = totals(&all);
        assert_eq!(t.routes, 4);
        assert!((t.driving_score - 85.0).abs() < 1e-9);
        assert!((t.success_rate - 50.0).abs() < 1e-9);
        assert_eq!(t.not_run, 4);
        let by_w = group(&rs, |r| weather_kind(&r.weather));
        assert_eq!(by_w["clear"].len(), 3);
        assert_eq!(by_w["dust"].len(), 1);
    }

    #[test]
    fn every_label_character_has_a_glyph() {
        for ch in "driving score by task and weather 0123456789 -.:% haul-road ramp-ascent broken-down-truck obstacle-boulder clear dust fog rain night".chars() {
            assert!(ch == ' ' || glyph(ch) != [0; 7], "{ch:?}");
        }
    }
}
