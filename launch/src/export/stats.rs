//! The dataset's statistics report: scenes, frames and keyframes per split,
//! task and weather, and the occupancy labels' class frequencies, as
//! `OUT/stats.md` and `OUT/stats.png`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use mineloop_sim::occupancy::{Class, OccupancyGrid};

use super::ExportError;
use super::log::SceneLog;
use crate::plot::Image;

#[derive(Clone, Debug)]
struct SceneStat {
    split: String,
    task: String,
    weather: String,
    frames: usize,
    keyframes: usize,
}

/// What the report counts, gathered while the export runs.
#[derive(Clone, Debug, Default)]
pub struct Stats {
    /// Voxels of each class over every grid (index = class), unseen last.
    pub class_counts: [u64; 12],
    /// Grids counted.
    pub grids: u64,
    scenes: Vec<SceneStat>,
}

impl Stats {
    /// Counts a grid's unknown-aware labels.
    pub fn add_grid(&mut self, g: &OccupancyGrid) {
        for (a, b) in self.class_counts.iter_mut().zip(g.class_counts()) {
            *a += b;
        }
        self.grids += 1;
    }

    /// Adds what another thread counted.
    pub fn merge(&mut self, other: Stats) {
        for (a, b) in self.class_counts.iter_mut().zip(other.class_counts) {
            *a += b;
        }
        self.grids += other.grids;
        self.scenes.extend(other.scenes);
    }

    /// Counts a scene.
    pub fn add_scene(&mut self, l: &SceneLog) {
        self.scenes.push(SceneStat {
            split: l.source.split.clone(),
            task: l.source.task.clone(),
            weather: l
                .source
                .weather
                .split(':')
                .next()
                .unwrap_or("unknown")
                .to_string(),
            frames: l.ticks.len(),
            keyframes: l.keyframes().len(),
        });
    }
}

fn class_names() -> Vec<&'static str> {
    let mut v: Vec<&'static str> = Class::ALL.iter().map(|c| c.name()).collect();
    v.push("unknown");
    v
}

/// (scenes, frames, keyframes) per key.
fn group(st: &Stats, key: impl Fn(&SceneStat) -> String) -> BTreeMap<String, [usize; 3]> {
    let mut m: BTreeMap<String, [usize; 3]> = BTreeMap::new();
    for s in &st.scenes {
        let e = m.entry(key(s)).or_default();
        e[0] += 1;
        e[1] += s.frames;
        e[2] += s.keyframes;
    }
    m
}

/// The report as Markdown.
pub fn markdown(st: &Stats, name: &str) -> String {
    let mut s = String::new();
    let frames: usize = st.scenes.iter().map(|x| x.frames).sum();
    let keys: usize = st.scenes.iter().map(|x| x.keyframes).sum();
    let _ = writeln!(s, "# MineLoop dataset `{name}`: statistics\n");
    let _ = writeln!(
        s,
        "{} scenes, {frames} frames (10 Hz ticks), {keys} keyframes (2 Hz samples).\n",
        st.scenes.len()
    );
    for (title, key) in [
        (
            "split",
            (|x: &SceneStat| x.split.clone()) as fn(&SceneStat) -> String,
        ),
        ("task", |x: &SceneStat| x.task.clone()),
        ("weather", |x: &SceneStat| x.weather.clone()),
    ] {
        let _ = writeln!(s, "## By {title}\n");
        let _ = writeln!(s, "| {title} | scenes | frames | keyframes |");
        let _ = writeln!(s, "|---|---:|---:|---:|");
        for (k, [n, f, kf]) in group(st, key) {
            let _ = writeln!(s, "| {k} | {n} | {f} | {kf} |");
        }
        s.push('\n');
    }
    let (tasks, weathers, grid) = task_weather(st);
    let _ = writeln!(s, "## Keyframes by task and weather\n");
    let _ = writeln!(s, "| task | {} |", weathers.join(" | "));
    let _ = writeln!(s, "|---|{}", "---:|".repeat(weathers.len()));
    for (i, t) in tasks.iter().enumerate() {
        let cells: Vec<String> = grid[i].iter().map(|v| v.to_string()).collect();
        let _ = writeln!(s, "| {t} | {} |", cells.join(" | "));
    }
    s.push('\n');
    let _ = writeln!(s, "## Occupancy labels\n");
    if st.grids == 0 {
        let _ = writeln!(s, "No occupancy grid was exported.\n");
    } else {
        let total: u64 = st.class_counts.iter().sum();
        let known = total - st.class_counts[11];
        let _ = writeln!(
            s,
            "Over {} grids, unknown-aware labels (a voxel no sensor ray reached is `unknown`).\n",
            st.grids
        );
        let _ = writeln!(s, "| class | voxels | of all | of seen |");
        let _ = writeln!(s, "|---|---:|---:|---:|");
        for (i, n) in class_names().iter().enumerate() {
            let c = st.class_counts[i];
            let of_known = if i == 11 || known == 0 {
                "".to_string()
            } else {
                format!("{:.4} %", 100.0 * c as f64 / known as f64)
            };
            let _ = writeln!(
                s,
                "| {n} | {c} | {:.4} % | {of_known} |",
                100.0 * c as f64 / total.max(1) as f64
            );
        }
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "![Keyframes by task and weather, and class frequencies](stats.png)"
    );
    s
}

fn task_weather(st: &Stats) -> (Vec<String>, Vec<String>, Vec<Vec<usize>>) {
    let tasks: Vec<String> = group(st, |x| x.task.clone()).into_keys().collect();
    let weathers: Vec<String> = group(st, |x| x.weather.clone()).into_keys().collect();
    let mut grid = vec![vec![0usize; weathers.len()]; tasks.len()];
    for s in &st.scenes {
        let i = tasks.iter().position(|t| *t == s.task).unwrap_or(0);
        let j = weathers.iter().position(|w| *w == s.weather).unwrap_or(0);
        grid[i][j] += s.keyframes;
    }
    (tasks, weathers, grid)
}

/// The picture: keyframes by task and weather (left), the class
/// frequencies on a log scale (right).
fn picture(st: &Stats, path: &Path) -> Result<(), String> {
    let (tasks, weathers, grid) = task_weather(st);
    let (cell_w, cell_h, left, top) = (110, 44, 250, 90);
    let table_w = left + cell_w * weathers.len().max(1) + 40;
    let bars_left = table_w + 240;
    let bar_w = 420;
    let names = class_names();
    let h = (top + cell_h * tasks.len().max(1) + 30).max(top + 28 * names.len() + 40);
    let w = bars_left + bar_w + 140;
    let mut img = Image::new(w, h);
    img.text(20, 20, "KEYFRAMES BY TASK AND WEATHER", 3, [20, 20, 20]);
    let max = grid.iter().flatten().copied().max().unwrap_or(0).max(1);
    for (j, c) in weathers.iter().enumerate() {
        img.text(left + j * cell_w + 8, top - 28, c, 2, [40, 40, 40]);
    }
    for (i, t) in tasks.iter().enumerate() {
        img.text(10, top + i * cell_h + 16, t, 2, [40, 40, 40]);
        for (j, &v) in grid[i].iter().enumerate() {
            let (x, y) = (left + j * cell_w, top + i * cell_h);
            let k = v as f64 / max as f64;
            let c = [
                (235.0 - 175.0 * k) as u8,
                (240.0 - 110.0 * k) as u8,
                (250.0 - 40.0 * k) as u8,
            ];
            img.rect(x + 2, y + 2, cell_w - 4, cell_h - 4, c);
            img.text(x + 14, y + 14, &v.to_string(), 2, [20, 20, 20]);
        }
    }
    img.text(
        table_w,
        20,
        "OCCUPANCY CLASS FREQUENCY (LOG)",
        3,
        [20, 20, 20],
    );
    let total: u64 = st.class_counts.iter().sum::<u64>().max(1);
    // Log scale from 1e-7 to 1 of all voxels.
    for (i, n) in names.iter().enumerate() {
        let y = top + i * 28;
        img.text(table_w, y + 4, n, 2, [40, 40, 40]);
        let f = st.class_counts[i] as f64 / total as f64;
        let len = if f > 0.0 {
            (((f.log10() + 7.0) / 7.0).clamp(0.0, 1.0) * bar_w as f64) as usize
        } else {
            0
        };
        let color = if i == 11 {
            [150, 150, 150]
        } else {
            [70, 130, 200]
        };
        img.rect(bars_left, y, len.max(1), 20, color);
        let pct = 100.0 * f;
        let label = if pct == 0.0 || pct >= 0.01 {
            format!("{pct:.3}%")
        } else {
            format!("{pct:.1e}%")
        };
        img.text(bars_left + len + 8, y + 4, &label, 2, [40, 40, 40]);
    }
    img.save(path)
}

/// Writes `stats.md` and `stats.png` into `out`; returns the Markdown's path.
pub fn write(st: &Stats, out: &Path, name: &str) -> Result<PathBuf, ExportError> {
    let md = out.join("stats.md");
    std::fs::write(&md, markdown(st, name)).map_err(|source| ExportError::Write {
        path: md.clone(),
        source,
    })?;
    let png = out.join("stats.png");
    picture(st, &png).map_err(|e| ExportError::Write {
        path: png.clone(),
        source: std::io::Error::other(e),
    })?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_counts_scenes_by_task_and_weather_and_classes() {
        let mut st = Stats::default();
        for (task, weather, k) in [
            ("haul-road", "clear", 10),
            ("haul-road", "dust", 7),
            ("ramp-ascent", "clear", 5),
        ] {
            st.scenes.push(SceneStat {
                split: "val".into(),
                task: task.into(),
                weather: weather.into(),
                frames: k * 5,
                keyframes: k,
            });
        }
        st.class_counts[0] = 900;
        st.class_counts[2] = 50;
        st.class_counts[11] = 50;
        st.grids = 1;
        let md = markdown(&st, "t");
        assert!(
            md.contains("3 scenes, 110 frames (10 Hz ticks), 22 keyframes"),
            "{md}"
        );
        assert!(md.contains("| haul-road | 10 | 7 |"), "{md}");
        assert!(md.contains("| ramp-ascent | 5 | 0 |"), "{md}");
        assert!(
            md.contains("| haul-road | 50 | 5.0000 % | 5.2632 % |"),
            "{md}"
        );
        let dir = std::env::temp_dir().join(format!("stats-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        picture(&st, &dir.join("s.png")).expect("png");
        assert!(std::fs::metadata(dir.join("s.png")).expect("png").len() > 1000);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
