//! `mineloop export`: the planning dataset from recorded logs. The logs are
//! the source of truth; the export converts them into
//!
//! - a nuScenes-format dataset (`OUT/v1.0-<name>/*.json`, `samples/`,
//!   `sweeps/`, `maps/`) that the official devkit loads, or
//! - the planning extras (`OUT/planning/*.npy` and `meta.json`): per
//!   keyframe the navigation command, target point, ego state, the future
//!   ego trajectory and the occupancy labels with their future frames, as
//!   NumPy arrays that map into memory;
//!
//! and, with either, a statistics report (`OUT/stats.md`, `OUT/stats.png`).
//! See docs/DATASET.md for the formats.

pub mod geom;
pub mod log;
pub mod npy;
mod nuscenes;
mod planning;
mod stats;

use std::path::{Path, PathBuf};

use serde::Serialize;

pub use log::SceneLog;

/// What went wrong, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A log that cannot be read or lacks what the export needs.
    #[error("{path}: {message}")]
    Log {
        /// The log.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An output that cannot be written.
    #[error("{path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Arguments or inputs that do not make a dataset.
    #[error("{0}")]
    Input(String),
}

/// The error of a failed write to `path`.
pub(crate) fn io(path: &Path) -> impl Fn(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Write {
        path: path.to_path_buf(),
        source,
    }
}

/// The export's output format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// nuScenes tables and data files.
    NuScenes,
    /// The planning extras (NumPy arrays).
    Planning,
}

/// What to export and where.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Output format.
    pub format: Format,
    /// Collection directories (with `collection.json`), directories of
    /// `.mcap` logs, or log files.
    pub logs: Vec<PathBuf>,
    /// Output directory.
    pub out: PathBuf,
    /// Dataset name: the tables go to `OUT/v1.0-<name>`.
    pub name: String,
    /// Future frames of occupancy per keyframe (0.5 s apart).
    pub future_steps: usize,
    /// A progress bar on stderr.
    pub progress: bool,
}

/// One scene to export: a log and what the collection says it is.
#[derive(Clone, Debug, Serialize)]
pub struct SceneSource {
    /// The log.
    pub log: PathBuf,
    /// Split (`train`, `val`, `test`; `unknown` for a log from elsewhere).
    pub split: String,
    /// Task.
    pub task: String,
    /// Weather.
    pub weather: String,
}

/// What an export wrote.
#[derive(Clone, Debug, Serialize)]
pub struct ExportSummary {
    /// `nuscenes` or `planning`.
    pub format: String,
    /// Scenes.
    pub scenes: usize,
    /// Ticks (10 Hz frames).
    pub frames: usize,
    /// Keyframes (samples, 2 Hz).
    pub keyframes: usize,
    /// Sample data records (nuScenes) or arrays (planning).
    pub records: usize,
    /// Box annotations (nuScenes).
    pub annotations: usize,
    /// Bytes written.
    pub bytes: u64,
    /// Wall time (s).
    pub wall_s: f64,
    /// Where the dataset is.
    pub root: PathBuf,
    /// The statistics report.
    pub stats: PathBuf,
}

/// A deterministic nuScenes token (32 hex digits) of its parts: the same
/// logs always give the same tokens, in both formats.
pub fn token(parts: &[&str]) -> String {
    // FNV-1a, 128 bit, then a bijective avalanche of the two halves (FNV
    // alone leaves tokens of near names looking alike).
    let mut h: u128 = 0x6c62272e07bb014262b821756295c58d;
    for (i, p) in parts.iter().enumerate() {
        if i > 0 {
            h ^= 0x1f;
            h = h.wrapping_mul(0x0000000001000000000000000000013B);
        }
        for b in p.bytes() {
            h ^= b as u128;
            h = h.wrapping_mul(0x0000000001000000000000000000013B);
        }
    }
    let fmix = |mut k: u64| {
        k ^= k >> 33;
        k = k.wrapping_mul(0xff51afd7ed558ccd);
        k ^= k >> 33;
        k = k.wrapping_mul(0xc4ceb9fe1a85ec53);
        k ^ (k >> 33)
    };
    let (mut hi, mut lo) = ((h >> 64) as u64, h as u64);
    lo = fmix(lo ^ hi);
    hi = fmix(hi ^ lo);
    lo = fmix(lo ^ hi);
    format!("{hi:016x}{lo:016x}")
}

/// 2026-01-01T00:00:00Z in microseconds: scene `k` of an export starts `k`
/// days after it, and a sample's timestamp is that plus its simulation time.
pub const EPOCH_US: i64 = 1_767_225_600_000_000;

/// The timestamp (µs) of simulation time `t_ns` in the export's scene `k`.
pub fn timestamp_us(k: usize, t_ns: u64) -> i64 {
    EPOCH_US + k as i64 * 86_400_000_000 + (t_ns / 1000) as i64
}

/// The export's global frame is the simulator's world frame moved so that
/// the terrain's lower-left corner is the origin (nuScenes maps start at
/// zero): `global = world + offset`.
pub fn global_offset(world: &mineloop_sim::world::World) -> [f64; 3] {
    [-world.terrain.x0, -world.terrain.y0, 0.0]
}

/// The scenes in `inputs`: a directory with `collection.json` gives its
/// scenes with their split, task and weather; another directory gives its
/// `.mcap` files (and those in its `logs/`); a file is one log.
pub fn discover(inputs: &[PathBuf]) -> Result<Vec<SceneSource>, ExportError> {
    let mut out = Vec::new();
    for input in inputs {
        let summary = input.join("collection.json");
        if input.is_file() {
            out.push(unknown_source(input.clone()));
        } else if summary.is_file() {
            let text = std::fs::read(&summary).map_err(|e| ExportError::Log {
                path: summary.clone(),
                message: e.to_string(),
            })?;
            let c: crate::bench::CollectionSummary =
                serde_json::from_slice(&text).map_err(|e| ExportError::Log {
                    path: summary.clone(),
                    message: format!("not a collection summary: {e}"),
                })?;
            for s in c.scenes {
                let log = locate(input, &s.log).ok_or_else(|| ExportError::Log {
                    path: summary.clone(),
                    message: format!(
                        "scene {}: its log {} is not there (nor in {})",
                        s.id,
                        s.log.display(),
                        input.join("logs").display()
                    ),
                })?;
                out.push(SceneSource {
                    log,
                    split: c.split.clone(),
                    task: s.task,
                    weather: s.weather,
                });
            }
        } else if input.is_dir() {
            let mut logs = Vec::new();
            for dir in [input.clone(), input.join("logs")] {
                let Ok(rd) = std::fs::read_dir(&dir) else {
                    continue;
                };
                for e in rd.flatten() {
                    let p = e.path();
                    if p.extension().is_some_and(|x| x == "mcap") {
                        logs.push(p);
                    }
                }
            }
            if logs.is_empty() {
                return Err(ExportError::Input(format!(
                    "{}: no collection.json and no .mcap logs",
                    input.display()
                )));
            }
            logs.sort();
            out.extend(logs.into_iter().map(unknown_source));
        } else {
            return Err(ExportError::Input(format!(
                "{}: no such file or directory",
                input.display()
            )));
        }
    }
    if out.is_empty() {
        return Err(ExportError::Input("no logs to export".into()));
    }
    Ok(out)
}

fn unknown_source(log: PathBuf) -> SceneSource {
    SceneSource {
        log,
        split: "unknown".into(),
        task: "unknown".into(),
        weather: "unknown".into(),
    }
}

/// A collection's log path: as written, or under the collection's `logs/`
/// (a collection that was moved).
fn locate(collection: &Path, log: &Path) -> Option<PathBuf> {
    if log.is_file() {
        return Some(log.to_path_buf());
    }
    let moved = collection.join("logs").join(log.file_name()?);
    moved.is_file().then_some(moved)
}

/// Reads every log (the first pass: a bad log stops the export before
/// anything is written), fills in what the built-in route set knows about
/// logs from outside a collection, and refuses two logs of one scene.
pub fn index_all(
    sources: Vec<SceneSource>,
    bar: &indicatif::ProgressBar,
) -> Result<Vec<SceneLog>, ExportError> {
    let routes = crate::bench::routes::RouteSet::builtin().ok();
    let read = par_map(&sources, bar, |_, s| SceneLog::read(s.clone()))?;
    let mut logs: Vec<SceneLog> = Vec::with_capacity(read.len());
    for mut l in read {
        if l.source.split == "unknown"
            && let Some(r) = routes
                .as_ref()
                .and_then(|rs| rs.route.iter().find(|r| r.id == l.scenario.name))
        {
            l.source.split = r.split.clone();
            l.source.task = r.task.clone();
            l.source.weather = r.weather.clone();
        }
        if let Some(other) = logs.iter().find(|o| o.scenario.name == l.scenario.name) {
            return Err(ExportError::Input(format!(
                "scene {} is in two logs, {} and {}: export one of them",
                l.scenario.name,
                other.path().display(),
                l.path().display()
            )));
        }
        if l.keyframes().is_empty() {
            return Err(ExportError::Log {
                path: l.path().to_path_buf(),
                message: "no keyframe in the log (no /sim/bundle with keyframe set)".into(),
            });
        }
        logs.push(l);
    }
    Ok(logs)
}

/// The world a log was driven in, rebuilt from its scenario and seed.
pub fn world_of(log: &SceneLog) -> Result<mineloop_sim::world::World, ExportError> {
    mineloop_sim::world::generate(&log.scenario, log.seed).map_err(|e| ExportError::Log {
        path: log.path().to_path_buf(),
        message: format!("the scenario's world cannot be rebuilt: {e}"),
    })
}

fn progress_bar(on: bool, n: usize, what: &str) -> indicatif::ProgressBar {
    if !on {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(n as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{msg:>10} [{bar:30}] {pos}/{len} scenes, {elapsed} elapsed, ETA {eta}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(what.to_string());
    bar
}

/// `f` for every log, on every core, with a `Stats` of its own for each;
/// the results in log order.
pub(crate) fn on_threads<T: Send>(
    logs: &[SceneLog],
    bar: &indicatif::ProgressBar,
    f: impl Fn(usize, &SceneLog, &mut stats::Stats) -> Result<T, ExportError> + Sync,
) -> Result<Vec<(T, stats::Stats)>, ExportError> {
    par_map(logs, bar, |k, l| {
        let mut st = stats::Stats::default();
        f(k, l, &mut st).map(|t| (t, st))
    })
}

/// `f` for every item, on every core (an item a thread at a time), the
/// results in item order; the first error stops the rest.
fn par_map<I: Sync, T: Send>(
    items: &[I],
    bar: &indicatif::ProgressBar,
    f: impl Fn(usize, &I) -> Result<T, ExportError> + Sync,
) -> Result<Vec<T>, ExportError> {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(items.len())
        .max(1);
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    type Slot<T> = std::sync::Mutex<Option<Result<T, ExportError>>>;
    let slots: Vec<Slot<T>> = items.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= items.len() || failed.load(Ordering::Relaxed) {
                        break;
                    }
                    let r = f(k, &items[k]);
                    if r.is_err() {
                        failed.store(true, Ordering::Relaxed);
                    }
                    if let Ok(mut slot) = slots[k].lock() {
                        *slot = Some(r);
                    }
                    bar.inc(1);
                }
            });
        }
    });
    let mut out = Vec::with_capacity(items.len());
    for slot in slots {
        match slot.into_inner().ok().flatten() {
            Some(Ok(x)) => out.push(x),
            Some(Err(e)) => return Err(e),
            // Not run: a scene failed, and its error comes in its place.
            None => continue,
        }
    }
    if out.len() != items.len() {
        return Err(ExportError::Input("a worker thread stopped early".into()));
    }
    Ok(out)
}

/// `OUT/splits.json`: the scene names of each split, the benchmark's
/// splits, for training code that picks nuScenes scenes by name (as the
/// devkit's own `splits.py` does for nuScenes).
fn write_splits(out: &Path, logs: &[SceneLog]) -> Result<(), ExportError> {
    let mut splits: std::collections::BTreeMap<&str, Vec<&str>> = Default::default();
    for l in logs {
        splits
            .entry(l.source.split.as_str())
            .or_default()
            .push(l.scenario.name.as_str());
    }
    let path = out.join("splits.json");
    let text = serde_json::to_vec_pretty(&splits).map_err(|e| ExportError::Write {
        path: path.clone(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&path, text).map_err(io(&path))
}

/// Bytes under `dir`.
pub fn disk_bytes(dir: &Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return 0;
    };
    rd.flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => disk_bytes(&e.path()),
            Ok(_) => e.metadata().map_or(0, |m| m.len()),
            Err(_) => 0,
        })
        .sum()
}

/// Runs the export.
pub fn export(opts: &ExportOptions) -> Result<ExportSummary, ExportError> {
    let start = std::time::Instant::now();
    if opts.name.is_empty()
        || !opts
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(ExportError::Input(format!(
            "--name {:?}: use letters, digits, - and _",
            opts.name
        )));
    }
    let sources = discover(&opts.logs)?;
    let bar = progress_bar(opts.progress, sources.len(), "indexing");
    let logs = index_all(sources, &bar)?;
    bar.finish_and_clear();
    std::fs::create_dir_all(&opts.out).map_err(io(&opts.out))?;
    let mut st = stats::Stats::default();
    let bar = progress_bar(opts.progress, logs.len(), "exporting");
    let (root, records, annotations) = match opts.format {
        Format::NuScenes => {
            let mut w = nuscenes::Writer::new(&opts.out, &opts.name)?;
            let scenes = on_threads(&logs, &bar, |k, l, st| {
                nuscenes::scene_tables(&opts.out, l, k, st)
            })?;
            for (tables, s) in scenes {
                w.add(tables);
                st.merge(s);
            }
            let (records, annotations) = w.finish()?;
            write_splits(&opts.out, &logs)?;
            (opts.out.clone(), records, annotations)
        }
        Format::Planning => {
            let dir = opts.out.join("planning");
            let records =
                planning::write(&logs, &dir, &opts.name, opts.future_steps, &mut st, &bar)?;
            (dir, records, 0)
        }
    };
    bar.finish_and_clear();
    for l in &logs {
        st.add_scene(l);
    }
    let stats_md = stats::write(&st, &opts.out, &opts.name)?;
    Ok(ExportSummary {
        format: match opts.format {
            Format::NuScenes => "nuscenes".into(),
            Format::Planning => "planning".into(),
        },
        scenes: logs.len(),
        frames: logs.iter().map(|l| l.ticks.len()).sum(),
        keyframes: logs.iter().map(|l| l.keyframes().len()).sum(),
        records,
        annotations,
        bytes: disk_bytes(&root),
        wall_s: start.elapsed().as_secs_f64(),
        root,
        stats: stats_md,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_stable_distinct_and_hex() {
        let a = token(&["sample", "val-haul-road-clear-01", "5"]);
        assert_eq!(a, token(&["sample", "val-haul-road-clear-01", "5"]));
        assert_eq!(a.len(), 32);
        assert!(a.chars().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a, token(&["sample", "val-haul-road-clear-01", "10"]));
        // Part boundaries matter.
        assert_ne!(token(&["ab", "c"]), token(&["a", "bc"]));
    }

    #[test]
    fn timestamps_are_microseconds_from_2026_one_day_a_scene() {
        assert_eq!(timestamp_us(0, 0), EPOCH_US);
        assert_eq!(timestamp_us(0, 500_000_000), EPOCH_US + 500_000);
        assert_eq!(timestamp_us(2, 0) - timestamp_us(1, 0), 86_400_000_000);
    }
}
