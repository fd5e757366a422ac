//! Privileged ground-truth messages: the road scene and the agents, as our
//! own `AgentStates` for programs and as Foxglove `SceneUpdate`s for eyes.

use std::time::Duration;

use mineloop_protocol::foxglove as fg;
use mineloop_protocol::{duration_to_timestamp, stamp, v1};

use crate::regions::RegionKind;
use crate::server::{point, pose_msg};
use crate::sim::Simulation;
use crate::traffic::{Activity, Agent, MachineKind, Traffic};

fn color(r: f64, g: f64, b: f64) -> fg::Color {
    fg::Color { r, g, b, a: 1.0 }
}

fn line(pts: Vec<fg::Point3>, c: fg::Color) -> fg::LinePrimitive {
    fg::LinePrimitive {
        r#type: fg::line_primitive::Type::LineStrip as i32,
        pose: Some(pose_msg(&rapier3d::prelude::Pose::identity())),
        thickness: 0.5,
        scale_invariant: false,
        points: pts,
        color: Some(c),
        colors: vec![],
        indices: vec![],
    }
}

/// Outline colour of a region kind in the 3-D scene.
fn region_color(kind: RegionKind) -> fg::Color {
    match kind {
        RegionKind::HaulRoad | RegionKind::Intersection => color(0.75, 0.75, 0.78),
        RegionKind::Ramp => color(0.45, 0.55, 0.95),
        RegionKind::Loading => color(0.95, 0.8, 0.2),
        RegionKind::Dumping => color(0.95, 0.5, 0.15),
        RegionKind::WorkZone => color(1.0, 0.25, 0.1),
        RegionKind::Berm => color(0.55, 0.4, 0.28),
        RegionKind::NoGo => color(0.6, 0.1, 0.1),
        RegionKind::PitWall => color(0.45, 0.38, 0.3),
    }
}

/// The regions' outlines and the road once per episode: carriageway edges,
/// the lane divider, the ego's route (its lane's centreline), the loading
/// and dumping bays' paths and the junctions' turns.
pub fn scene(sim: &Simulation) -> fg::SceneUpdate {
    let road = &sim.world.road;
    let edge = |road: &crate::world::Route, side: f64| {
        road.points
            .iter()
            .map(|p| {
                let [x, y] = p.beside(side * p.half_width);
                point(x, y, p.z + 0.1)
            })
            .collect::<Vec<_>>()
    };
    let along = |r: &crate::world::Route| {
        r.points
            .iter()
            .map(|p| point(p.x, p.y, p.z + 0.1))
            .collect::<Vec<_>>()
    };
    // Region outlines a little above the ground, one line loop a ring.
    let t = &sim.world.terrain;
    let mut region_lines = Vec::new();
    for r in sim.world.regions.all() {
        let c = region_color(r.kind);
        for ring in &r.rings {
            let mut pts: Vec<fg::Point3> = ring
                .iter()
                .map(|p| point(p[0], p[1], t.height_at(p[0], p[1]) + 0.3))
                .collect();
            if let Some(first) = pts.first().cloned() {
                pts.push(first);
            }
            region_lines.push(line(pts, c));
        }
    }
    fg::SceneUpdate {
        deletions: vec![],
        entities: vec![
            fg::SceneEntity {
                timestamp: Some(duration_to_timestamp(Duration::ZERO)),
                frame_id: "world".into(),
                id: "regions".into(),
                lifetime: None,
                frame_locked: false,
                metadata: vec![],
                cubes: vec![],
                lines: region_lines,
                texts: vec![],
            },
            fg::SceneEntity {
                timestamp: Some(duration_to_timestamp(Duration::ZERO)),
                frame_id: "world".into(),
                id: "route".into(),
                lifetime: None,
                frame_locked: false,
                metadata: vec![],
                cubes: vec![],
                lines: std::iter::once(line(along(sim.world.route()), color(1.0, 0.8, 0.0)))
                    .chain(
                        std::iter::once(road)
                            .chain(sim.world.junctions.iter().map(|j| &j.crossing))
                            .flat_map(|r| {
                                [
                                    line(along(r), color(0.6, 0.6, 0.6)),
                                    line(edge(r, 1.0), color(0.9, 0.9, 0.9)),
                                    line(edge(r, -1.0), color(0.9, 0.9, 0.9)),
                                ]
                            }),
                    )
                    // The bays' paths on the pads: approach and exit
                    // cyan, the reverse into the spot magenta.
                    .chain(sim.world.bays.iter().flat_map(|b| &b.legs).map(|l| {
                        let c = if l.reverse {
                            color(0.9, 0.2, 0.8)
                        } else {
                            color(0.2, 0.8, 0.9)
                        };
                        line(along(&l.path), c)
                    }))
                    // A wheel loader's V between the face and the truck,
                    // orange.
                    .chain(
                        sim.world
                            .loader
                            .iter()
                            .flat_map(|w| &w.paths)
                            .map(|l| line(along(&l.path), color(1.0, 0.5, 0.1))),
                    )
                    // The junctions' turns, green.
                    .chain(
                        sim.world
                            .lanes
                            .iter()
                            .filter(|l| l.turn.is_some())
                            .map(|l| line(along(&l.path), color(0.35, 0.8, 0.35))),
                    )
                    .collect(),
                texts: vec![],
            },
        ],
    }
}

fn kind_msg(k: MachineKind) -> v1::AgentKind {
    match k {
        MachineKind::HaulTruck => v1::AgentKind::HaulTruck,
        MachineKind::LightVehicle => v1::AgentKind::LightVehicle,
        MachineKind::Boulder => v1::AgentKind::Boulder,
        MachineKind::Cone => v1::AgentKind::Cone,
        MachineKind::Excavator => v1::AgentKind::Excavator,
        MachineKind::BrokenDownTruck => v1::AgentKind::BrokenDownTruck,
        MachineKind::WheelLoader => v1::AgentKind::WheelLoader,
        MachineKind::FallenMaterial => v1::AgentKind::FallenMaterial,
    }
}

fn activity_msg(a: Activity) -> v1::AgentActivity {
    match a {
        Activity::Driving => v1::AgentActivity::Driving,
        Activity::Following => v1::AgentActivity::Following,
        Activity::Stopped => v1::AgentActivity::Stopped,
        Activity::Static => v1::AgentActivity::Static,
        Activity::Loading => v1::AgentActivity::Loading,
        Activity::Dumping => v1::AgentActivity::Dumping,
        Activity::Overtaking => v1::AgentActivity::Overtaking,
        Activity::Working => v1::AgentActivity::Working,
        Activity::Waiting => v1::AgentActivity::Unspecified,
    }
}

fn on_road(sim: &Simulation) -> impl Iterator<Item = &Agent> {
    sim.traffic.agents.iter().filter(|a| Traffic::is_on_road(a))
}

/// Every agent on the road at the current tick.
pub fn agent_states(sim: &Simulation) -> v1::AgentStates {
    let agents = on_road(sim)
        .map(|a| {
            let spec = a.spec();
            let v = sim.traffic.velocity(&sim.world, a);
            v1::AgentState {
                id: a.id,
                kind: kind_msg(a.kind) as i32,
                activity: activity_msg(a.activity) as i32,
                pose: Some(pose_msg(&a.pose)),
                size: Some(fg::Vector3 {
                    x: spec.length_m,
                    y: spec.width_m,
                    z: spec.height_m,
                }),
                velocity_world: Some(fg::Vector3 {
                    x: v[0],
                    y: v[1],
                    z: v[2],
                }),
                speed: a.v,
                loaded: a.loaded,
                mass_kg: a.mass_kg(),
                lane: sim.traffic.place(&sim.world, a).to_string(),
                lane_s: a.s,
            }
        })
        .collect();
    v1::AgentStates {
        stamp: Some(stamp(sim.tick, sim.sim_time_ns())),
        agents,
    }
}

/// The agents as boxes in their display colours
/// (`traffic::display_color`), one entity replaced every tick.
pub fn agents_scene(sim: &Simulation) -> fg::SceneUpdate {
    let cubes = on_road(sim)
        .map(|a| {
            let spec = a.spec();
            let [r, g, b] = crate::traffic::display_color(a.kind, a.loaded);
            fg::CubePrimitive {
                pose: Some(pose_msg(&a.pose)),
                size: Some(fg::Vector3 {
                    x: spec.length_m,
                    y: spec.width_m,
                    z: spec.height_m,
                }),
                color: Some(color(r as f64, g as f64, b as f64)),
            }
        })
        .collect();
    fg::SceneUpdate {
        deletions: vec![],
        entities: vec![fg::SceneEntity {
            timestamp: Some(duration_to_timestamp(Duration::from_nanos(
                sim.sim_time_ns(),
            ))),
            frame_id: "world".into(),
            id: "agents".into(),
            lifetime: None,
            frame_locked: false,
            metadata: vec![],
            cubes,
            lines: vec![],
            texts: vec![],
        }],
    }
}

/// The occupancy grid as a Foxglove `VoxelGrid` in the world frame: two
/// `uint8` fields per cell, `label` (the `occupancy::Class`, from geometry)
/// and `visibility` (`occupancy::SEEN_BY_*` bits; 0 is unknown space).
pub fn voxel_grid(g: &crate::occupancy::OccupancyGrid, sim_time_ns: u64) -> fg::VoxelGrid {
    let (nx, ny, _nz) = g.dims;
    let mut data = Vec::with_capacity(g.label.len() * 2);
    for (l, v) in g.label.iter().zip(&g.visibility) {
        data.push(*l);
        data.push(*v);
    }
    let half = g.yaw / 2.0;
    let field = |name: &str, offset: u32| fg::PackedElementField {
        name: name.into(),
        offset,
        r#type: fg::packed_element_field::NumericType::Uint8 as i32,
    };
    fg::VoxelGrid {
        timestamp: Some(mineloop_protocol::duration_to_timestamp(
            std::time::Duration::from_nanos(sim_time_ns),
        )),
        frame_id: "world".into(),
        pose: Some(fg::Pose {
            position: Some(fg::Vector3 {
                x: g.origin[0],
                y: g.origin[1],
                z: g.origin[2],
            }),
            orientation: Some(fg::Quaternion {
                x: 0.0,
                y: 0.0,
                z: half.sin(),
                w: half.cos(),
            }),
        }),
        row_count: ny as u32,
        column_count: nx as u32,
        cell_size: Some(fg::Vector3 {
            x: g.voxel_m,
            y: g.voxel_m,
            z: g.voxel_m,
        }),
        slice_stride: (nx * ny * 2) as u32,
        row_stride: (nx * 2) as u32,
        cell_stride: 2,
        fields: vec![field("label", 0), field("visibility", 1)],
        data,
    }
}

/// The grid of a `gt/occupancy` message, as [`voxel_grid`] wrote it: for
/// readers of logs (the dataset export). Errors say what does not fit.
pub fn grid_of_voxel_grid(m: &fg::VoxelGrid) -> Result<crate::occupancy::OccupancyGrid, String> {
    let names: Vec<&str> = m.fields.iter().map(|f| f.name.as_str()).collect();
    if names != ["label", "visibility"] || m.cell_stride != 2 {
        return Err(format!(
            "fields {names:?} with cell stride {}: expected label and visibility bytes, stride 2",
            m.cell_stride
        ));
    }
    let (nx, ny) = (m.column_count as usize, m.row_count as usize);
    if nx == 0
        || ny == 0
        || m.row_stride as usize != 2 * nx
        || m.slice_stride as usize != 2 * nx * ny
    {
        return Err(format!(
            "{nx} x {ny} cells with row stride {} and slice stride {}: not a packed grid",
            m.row_stride, m.slice_stride
        ));
    }
    if !m.data.len().is_multiple_of(2 * nx * ny) {
        return Err(format!(
            "{} bytes of data are not whole {nx} x {ny} slices",
            m.data.len()
        ));
    }
    let nz = m.data.len() / (2 * nx * ny);
    let (mut label, mut visibility) = (
        Vec::with_capacity(m.data.len() / 2),
        Vec::with_capacity(m.data.len() / 2),
    );
    for c in m.data.chunks_exact(2) {
        label.push(c[0]);
        visibility.push(c[1]);
    }
    let cell = m.cell_size.ok_or("no cell_size")?;
    let pose = m.pose.ok_or("no pose")?;
    let (p, q) = (
        pose.position.ok_or("no pose.position")?,
        pose.orientation.ok_or("no pose.orientation")?,
    );
    Ok(crate::occupancy::OccupancyGrid {
        voxel_m: cell.x,
        dims: (nx, ny, nz),
        origin: [p.x, p.y, p.z],
        yaw: mineloop_protocol::yaw_of(&q),
        label,
        visibility,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::occupancy::{OccupancyGrid, OccupancySpec};

    #[test]
    fn a_voxel_grid_message_reads_back_as_the_grid_it_was_made_from() {
        let spec = OccupancySpec {
            enabled: true,
            voxel_m: 0.5,
            extent_m: 10.0,
            z_below_m: 2.0,
            z_above_m: 3.0,
        };
        let mut g = OccupancyGrid::around(&spec, [100.0, -40.0, 7.0], 0.7);
        for (i, l) in g.label.iter_mut().enumerate() {
            *l = (i % 11) as u8;
        }
        for (i, v) in g.visibility.iter_mut().enumerate() {
            *v = (i % 4) as u8;
        }
        let back = grid_of_voxel_grid(&voxel_grid(&g, 5)).expect("reads back");
        assert_eq!(back.dims, g.dims);
        assert_eq!(back.label, g.label);
        assert_eq!(back.visibility, g.visibility);
        assert!((back.yaw - 0.7).abs() < 1e-9 && back.voxel_m == 0.5);
        assert_eq!(back.origin, g.origin);
        let mut bad = voxel_grid(&g, 5);
        bad.data.pop();
        assert!(
            grid_of_voxel_grid(&bad)
                .expect_err("a cut grid")
                .contains("whole")
        );
    }
}
