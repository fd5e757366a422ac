//! The planning extras: one row per keyframe, in NumPy arrays that map into
//! memory, described by `meta.json`. Rows are in scene order, keyframes in
//! time order within a scene; `meta.json` gives each scene's row range.
//!
//! | file | dtype | shape | what |
//! | --- | --- | --- | --- |
//! | `sample_token.npy` | `S32` | N | the nuScenes sample of the row |
//! | `scene.npy` | `i4` | N | index into `meta.json`'s scenes |
//! | `timestamp_us.npy` | `i8` | N | as the nuScenes sample |
//! | `ego_state.npy` | `f4` | N x 11 | see `EGO_STATE_COLUMNS` |
//! | `command.npy` | `u1` | N | `mineloop.v1.Command` |
//! | `target_point.npy` | `f4` | N x 2 | in the ego's heading frame (m) |
//! | `future_trajectory.npy` | `f4` | N x 6 x 3 | x, y, yaw at +0.5 s ... +3 s |
//! | `future_valid.npy` | `u1` | N x 6 | 1 where the log goes that far |
//! | `occupancy.npy` | `u1` | N x Z x Y x X | packed label and visibility |
//! | `occupancy_pose.npy` | `f4` | N x 4 | grid origin x, y, z and yaw (global) |
//! | `future_occupancy.npy` | `i4` | N x T | row of the grid at +0.5 s ... (-1: none) |
//!
//! The ego's heading frame is gravity-aligned, x forward, y left, at the
//! ego's pose origin: the frame the occupancy grid is aligned with. Future
//! occupancy is the later keyframe's own grid (rolling the simulation
//! forward is what the recorded future of the same run is), in its own
//! heading frame; `occupancy_pose` of that row places it.

use std::path::Path;

use mineloop_sim::occupancy::{Class, SEEN_BY_CAMERA, SEEN_BY_LIDAR};
use serde::Serialize;

use super::geom::yaw_of;
use super::log::{Payload, SceneLog};
use super::npy::{self, NpyWriter};
use super::stats::Stats;
use super::{ExportError, global_offset, io, timestamp_us, token, world_of};

/// Waypoints of the future trajectory.
pub const FUTURE_WAYPOINTS: usize = 6;
/// Their spacing (s).
pub const WAYPOINT_DT_S: f64 = 0.5;

/// Columns of `ego_state.npy`.
pub const EGO_STATE_COLUMNS: [&str; 11] = [
    "x_m",
    "y_m",
    "z_m",
    "yaw_rad",
    "pitch_rad",
    "roll_rad",
    "speed_mps",
    "v_forward_mps",
    "v_left_mps",
    "acceleration_mps2",
    "steering_angle_rad",
];

/// Low four bits of an occupancy byte: the class (`Class`, 0..=10).
pub const CLASS_MASK: u8 = 0x0f;
/// Set where a LiDAR ray reached the voxel.
pub const LIDAR_BIT: u8 = 0x10;
/// Set where a camera ray reached it.
pub const CAMERA_BIT: u8 = 0x20;

#[derive(Serialize)]
struct SceneMeta {
    name: String,
    split: String,
    task: String,
    weather: String,
    seed: u64,
    log: String,
    rows: [usize; 2],
}

#[derive(Serialize)]
struct Meta {
    format: &'static str,
    name: String,
    rows: usize,
    ego_state_columns: Vec<&'static str>,
    future_waypoints: usize,
    waypoint_dt_s: f64,
    future_occupancy_steps: usize,
    occupancy: OccMeta,
    commands: Vec<(i32, &'static str)>,
    scenes: Vec<SceneMeta>,
    splits: std::collections::BTreeMap<String, Vec<usize>>,
    global_frame: &'static str,
}

#[derive(Serialize)]
struct OccMeta {
    shape_zyx: [usize; 3],
    voxel_m: f64,
    classes: Vec<(u8, &'static str)>,
    class_mask: u8,
    lidar_bit: u8,
    camera_bit: u8,
    unknown: &'static str,
}

/// The packed byte of a voxel.
pub fn pack(label: u8, visibility: u8) -> u8 {
    (label & CLASS_MASK)
        | if visibility & SEEN_BY_LIDAR != 0 {
            LIDAR_BIT
        } else {
            0
        }
        | if visibility & SEEN_BY_CAMERA != 0 {
            CAMERA_BIT
        } else {
            0
        }
}

/// Writes `dir/file`, an array of `shape`.
fn save<T: npy::Elem>(
    dir: &Path,
    file: &str,
    shape: &[usize],
    values: &[T],
) -> Result<(), ExportError> {
    let p = dir.join(file);
    npy::write(&p, shape, values).map_err(io(&p))
}

/// Writes the arrays for `logs` into `dir`; returns the rows written.
pub fn write(
    logs: &[SceneLog],
    dir: &Path,
    name: &str,
    future_steps: usize,
    st: &mut Stats,
    bar: &indicatif::ProgressBar,
) -> Result<usize, ExportError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    // Every keyframe must have its grid; all grids one shape.
    let mut rows = 0usize;
    for l in logs {
        for i in l.keyframes() {
            if !l.ticks[i].occupancy {
                return Err(ExportError::Log {
                    path: l.path().to_path_buf(),
                    message: format!(
                        "keyframe at tick {} has no /gt/occupancy: record with occupancy on (`mineloop collect` does)",
                        l.ticks[i].tick
                    ),
                });
            }
            rows += 1;
        }
    }
    let n = rows;
    let occ_path = dir.join("occupancy.npy");
    let occ_file = std::fs::File::create(&occ_path).map_err(io(&occ_path))?;
    let shape: std::sync::OnceLock<((usize, usize, usize), f64)> = std::sync::OnceLock::new();
    let mut starts = Vec::with_capacity(logs.len());
    let mut row0 = 0usize;
    for l in logs {
        starts.push(row0);
        row0 += l.keyframes().len();
    }
    let per_scene = super::on_threads(logs, bar, |k, l, st| {
        scene_rows(l, k, starts[k], future_steps, st, &|row, grid| {
            let &(dims, voxel) = shape.get_or_init(|| (grid.dims, grid.voxel_m));
            if dims != grid.dims || voxel != grid.voxel_m {
                return Err(format!(
                    "a grid of {:?} voxels of {} m, where the export's are {dims:?} of {voxel} m: export logs with one occupancy setting together",
                    grid.dims, grid.voxel_m
                ));
            }
            let packed: Vec<u8> = grid
                .label
                .iter()
                .zip(&grid.visibility)
                .map(|(&lb, &vs)| pack(lb, vs))
                .collect();
            use std::os::unix::fs::FileExt;
            let at = (OCC_HEADER + row * packed.len()) as u64;
            occ_file
                .write_all_at(&packed, at)
                .map_err(|e| format!("{}: {e}", occ_path.display()))
        })
    })?;
    // The header, now that the shape is known; then the length checked.
    let ((nx, ny, nz), voxel_m) = shape.get().copied().unwrap_or(((0, 0, 0), 0.0));
    {
        use std::os::unix::fs::FileExt;
        let h = npy::header_sized("|u1", &[n, nz, ny, nx], OCC_HEADER).ok_or_else(|| {
            ExportError::Input(format!(
                "the occupancy header does not fit {OCC_HEADER} bytes"
            ))
        })?;
        occ_file.write_all_at(&h, 0).map_err(io(&occ_path))?;
        let want = (OCC_HEADER + n * nx * ny * nz) as u64;
        let len = occ_file.metadata().map_err(io(&occ_path))?.len();
        if len != want {
            return Err(ExportError::Write {
                path: occ_path.clone(),
                source: std::io::Error::other(format!("{len} bytes where the array needs {want}")),
            });
        }
        occ_file.sync_all().map_err(io(&occ_path))?;
    }
    let mut r = Rows::default();
    let mut scenes: Vec<SceneMeta> = Vec::new();
    for ((rows, s), l) in per_scene.into_iter().zip(logs) {
        st.merge(s);
        scenes.push(SceneMeta {
            name: l.scenario.name.clone(),
            split: l.source.split.clone(),
            task: l.source.task.clone(),
            weather: l.source.weather.clone(),
            seed: l.seed,
            log: l.path().display().to_string(),
            rows: [rows.row0, rows.row0 + rows.scene_of.len()],
        });
        r.append(rows);
    }
    let Rows {
        tokens,
        scene_of,
        stamp,
        ego,
        command,
        target,
        traj,
        valid,
        occ_pose,
        future,
        ..
    } = r;
    {
        let p = dir.join("sample_token.npy");
        let mut t = NpyWriter::create(&p, "|S32", &[n], 32).map_err(io(&p))?;
        t.write(&tokens).map_err(io(&p))?;
        t.finish().map_err(io(&p))?;
    }
    save(dir, "scene.npy", &[n], &scene_of)?;
    save(dir, "timestamp_us.npy", &[n], &stamp)?;
    save(dir, "ego_state.npy", &[n, EGO_STATE_COLUMNS.len()], &ego)?;
    save(dir, "command.npy", &[n], &command)?;
    save(dir, "target_point.npy", &[n, 2], &target)?;
    save(
        dir,
        "future_trajectory.npy",
        &[n, FUTURE_WAYPOINTS, 3],
        &traj,
    )?;
    save(dir, "future_valid.npy", &[n, FUTURE_WAYPOINTS], &valid)?;
    save(dir, "occupancy_pose.npy", &[n, 4], &occ_pose)?;
    save(dir, "future_occupancy.npy", &[n, future_steps], &future)?;
    let mut splits: std::collections::BTreeMap<String, Vec<usize>> = Default::default();
    for (i, s) in scenes.iter().enumerate() {
        splits.entry(s.split.clone()).or_default().push(i);
    }
    use mineloop_protocol::v1::Command as C;
    let meta = Meta {
        format: "mineloop-planning-v1",
        name: name.to_string(),
        rows: n,
        ego_state_columns: EGO_STATE_COLUMNS.to_vec(),
        future_waypoints: FUTURE_WAYPOINTS,
        waypoint_dt_s: WAYPOINT_DT_S,
        future_occupancy_steps: future_steps,
        occupancy: OccMeta {
            shape_zyx: [nz, ny, nx],
            voxel_m,
            classes: Class::ALL.iter().map(|c| (*c as u8, c.name())).collect(),
            class_mask: CLASS_MASK,
            lidar_bit: LIDAR_BIT,
            camera_bit: CAMERA_BIT,
            unknown: "a voxel with neither bit set was seen by no sensor: its unknown-aware label is unknown (255)",
        },
        commands: [
            C::Unspecified,
            C::FollowLane,
            C::TurnLeft,
            C::TurnRight,
            C::GoStraight,
            C::Stop,
        ]
        .iter()
        .map(|c| (*c as i32, c.as_str_name()))
        .collect(),
        scenes,
        splits,
        global_frame: "the simulator's world frame moved so that the terrain's lower-left corner is the origin, as in the nuScenes export",
    };
    let p = dir.join("meta.json");
    let text = serde_json::to_vec_pretty(&meta).map_err(|e| ExportError::Write {
        path: p.clone(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&p, text).map_err(io(&p))?;
    Ok(n)
}

/// Bytes before the occupancy array's data (its header, padded).
const OCC_HEADER: usize = 128;

/// The small arrays' rows of one scene (or of all, appended).
#[derive(Default)]
struct Rows {
    row0: usize,
    tokens: Vec<u8>,
    scene_of: Vec<i32>,
    stamp: Vec<i64>,
    ego: Vec<f32>,
    command: Vec<u8>,
    target: Vec<f32>,
    traj: Vec<f32>,
    valid: Vec<u8>,
    occ_pose: Vec<f32>,
    future: Vec<i32>,
}

impl Rows {
    fn append(&mut self, o: Rows) {
        self.tokens.extend(o.tokens);
        self.scene_of.extend(o.scene_of);
        self.stamp.extend(o.stamp);
        self.ego.extend(o.ego);
        self.command.extend(o.command);
        self.target.extend(o.target);
        self.traj.extend(o.traj);
        self.valid.extend(o.valid);
        self.occ_pose.extend(o.occ_pose);
        self.future.extend(o.future);
    }
}

/// Scene `k`'s rows, from `row0` on; its grids go to `put_grid(row, grid)`.
fn scene_rows(
    l: &SceneLog,
    k: usize,
    row0: usize,
    future_steps: usize,
    st: &mut Stats,
    put_grid: &dyn Fn(usize, &mineloop_sim::occupancy::OccupancyGrid) -> Result<(), String>,
) -> Result<Rows, ExportError> {
    let world = world_of(l)?;
    let off = global_offset(&world);
    let keys = l.keyframes();
    let name_s = l.scenario.name.clone();
    let step = (WAYPOINT_DT_S / l.scenario.episode.dt_s).round().max(1.0) as u64;
    let mut r = Rows {
        row0,
        ..Rows::default()
    };
    for (j, &i) in keys.iter().enumerate() {
        let t = &l.ticks[i];
        let mut tok = token(&["sample", &name_s, &t.tick.to_string()]).into_bytes();
        tok.resize(32, 0);
        r.tokens.extend_from_slice(&tok);
        r.scene_of.push(k as i32);
        r.stamp.push(timestamp_us(k, t.t_ns));
        let yaw = yaw_of(t.pose.q);
        let (c, s) = (yaw.cos(), yaw.sin());
        // World -> heading frame (yaw only).
        let to_heading = |dx: f64, dy: f64| (c * dx + s * dy, -s * dx + c * dy);
        let v = t.ego.velocity_world.map_or([0.0; 3], |v| [v.x, v.y, v.z]);
        let (vf, vl) = to_heading(v[0], v[1]);
        r.ego.extend(
            [
                t.pose.t[0] + off[0],
                t.pose.t[1] + off[1],
                t.pose.t[2] + off[2],
                yaw,
                t.ego.pitch,
                t.ego.roll,
                t.ego.speed,
                vf,
                vl,
                t.ego.acceleration,
                t.ego.steering_angle,
            ]
            .map(|x| x as f32),
        );
        let (cmd, tp) = match &t.nav {
            Some(nv) => {
                let tp = nv.target_point_world.map_or((0.0, 0.0), |p| {
                    to_heading(p.x - t.pose.t[0], p.y - t.pose.t[1])
                });
                (nv.command as u8, tp)
            }
            None => (0, (0.0, 0.0)),
        };
        r.command.push(cmd);
        r.target.extend([tp.0 as f32, tp.1 as f32]);
        for w in 1..=FUTURE_WAYPOINTS as u64 {
            let want = t.tick + w * step;
            match l.ticks.binary_search_by_key(&want, |x| x.tick) {
                Ok(f) => {
                    let p = l.ticks[f].pose;
                    let (x, y) = to_heading(p.t[0] - t.pose.t[0], p.t[1] - t.pose.t[1]);
                    let mut dyaw = yaw_of(p.q) - yaw;
                    dyaw = (dyaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI;
                    r.traj.extend([x as f32, y as f32, dyaw as f32]);
                    r.valid.push(1);
                }
                Err(_) => {
                    r.traj.extend([0.0; 3]);
                    r.valid.push(0);
                }
            }
        }
        for f in 1..=future_steps {
            r.future.push(if j + f < keys.len() {
                (row0 + j + f) as i32
            } else {
                -1
            });
        }
    }
    // The grids, in keyframe order (the log's order).
    let mut written = 0usize;
    l.stream(|p| {
        let Payload::Occupancy { tick, grid } = p else {
            return Ok(());
        };
        if !l.ticks[tick].keyframe {
            return Ok(());
        }
        let bad = |message: String| ExportError::Log {
            path: l.path().to_path_buf(),
            message: format!("/gt/occupancy at tick {}: {message}", l.ticks[tick].tick),
        };
        if keys.get(written) != Some(&tick) {
            return Err(bad("grids are not in keyframe order".into()));
        }
        put_grid(row0 + written, &grid).map_err(bad)?;
        st.add_grid(&grid);
        let o = grid.origin;
        r.occ_pose
            .extend([o[0] + off[0], o[1] + off[1], o[2] + off[2], grid.yaw].map(|x| x as f32));
        written += 1;
        Ok(())
    })?;
    if written != keys.len() {
        return Err(ExportError::Log {
            path: l.path().to_path_buf(),
            message: format!(
                "{} keyframes but {written} occupancy grids at them",
                keys.len()
            ),
        });
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_keeps_the_class_and_both_visibility_bits() {
        assert_eq!(pack(5, 0), 5);
        assert_eq!(pack(10, SEEN_BY_LIDAR), 10 | LIDAR_BIT);
        assert_eq!(
            pack(2, SEEN_BY_LIDAR | SEEN_BY_CAMERA),
            2 | LIDAR_BIT | CAMERA_BIT
        );
        assert_eq!(pack(0, SEEN_BY_CAMERA) & CLASS_MASK, 0);
    }
}
