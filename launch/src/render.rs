//! Bird's-eye PNG of a scene: hill-shaded terrain coloured by height, the
//! regions (haul road, ramps, berms, work zones, ...) and the lanes, the route, the agents (at the start, or at the
//! end of a log), and optionally the trajectory driven in a log.

use std::path::Path;

use mineloop_protocol::decode;
use mineloop_protocol::v1::{AgentKind, AgentStates, EgoState};
use mineloop_sim::Simulation;
use mineloop_sim::regions::RegionKind;
use mineloop_sim::traffic::{MachineKind, Traffic};
use mineloop_sim::world::World;

/// Largest side of the image in pixels.
const MAX_SIDE: usize = 1400;

/// A picture that cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The PNG could not be written.
    #[error("{path}: {message}")]
    Write {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
    /// The log could not be read.
    #[error(transparent)]
    Log(#[from] mineloop_recorder::InfoError),
}

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<[u8; 3]>,
    scale: f64,
    x0: f64,
    y1: f64,
}

impl Canvas {
    fn to_px(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.x0) * self.scale, (self.y1 - y) * self.scale)
    }

    fn dot(&mut self, x: f64, y: f64, r: f64, c: [u8; 3]) {
        let (cx, cy) = self.to_px(x, y);
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if ((dx * dx + dy * dy) as f64) <= r * r {
                    let (px, py) = (cx as i64 + dx, cy as i64 + dy);
                    if px >= 0 && py >= 0 && (px as usize) < self.w && (py as usize) < self.h {
                        self.px[py as usize * self.w + px as usize] = c;
                    }
                }
            }
        }
    }

    fn line(&mut self, pts: &[(f64, f64)], r: f64, c: [u8; 3]) {
        for w in pts.windows(2) {
            let (a, b) = (w[0], w[1]);
            let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt() * self.scale;
            let steps = len.ceil().max(1.0) as usize;
            for k in 0..=steps {
                let t = k as f64 / steps as f64;
                self.dot(a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1), r, c);
            }
        }
    }
}

/// An agent's footprint to draw.
#[derive(Clone, Copy, Debug)]
pub struct Footprint {
    /// Centre (m).
    pub x: f64,
    /// Centre (m).
    pub y: f64,
    /// Heading (rad).
    pub yaw: f64,
    /// Length and width (m).
    pub size: (f64, f64),
    /// Fill colour.
    pub color: [u8; 3],
}

fn kind_color(kind: MachineKind, loaded: bool) -> [u8; 3] {
    mineloop_sim::traffic::display_color(kind, loaded).map(|v| (v * 255.0).round() as u8)
}

/// The agents of a simulation at its current tick.
pub fn footprints_of(sim: &Simulation) -> Vec<Footprint> {
    sim.traffic
        .agents
        .iter()
        .filter(|a| Traffic::is_on_road(a))
        .map(|a| {
            let p = a.pose;
            let fwd = p.rotation * rapier3d::prelude::Vector::X;
            let spec = a.spec();
            Footprint {
                x: p.translation.x as f64,
                y: p.translation.y as f64,
                yaw: (fwd.y as f64).atan2(fwd.x as f64),
                size: (spec.length_m, spec.width_m),
                color: kind_color(a.kind, a.loaded),
            }
        })
        .collect()
}

/// The agents in the last `gt/agents` message of a log.
pub fn footprints_in_log(log: &Path) -> Result<Vec<Footprint>, RenderError> {
    let last = mineloop_recorder::read_messages(log)?
        .into_iter()
        .rev()
        .find(|m| m.topic == "/gt/agents")
        .and_then(|m| decode::<AgentStates>(&m.data).ok());
    Ok(last
        .map(|s| {
            s.agents
                .iter()
                .filter_map(|a| {
                    let pose = a.pose?;
                    let (p, q) = (pose.position?, pose.orientation?);
                    let size = a.size?;
                    let yaw = mineloop_protocol::yaw_of(&q);
                    let kind = match a.kind() {
                        AgentKind::LightVehicle => MachineKind::LightVehicle,
                        AgentKind::Boulder => MachineKind::Boulder,
                        AgentKind::BrokenDownTruck => MachineKind::BrokenDownTruck,
                        AgentKind::Cone => MachineKind::Cone,
                        AgentKind::Excavator => MachineKind::Excavator,
                        AgentKind::WheelLoader => MachineKind::WheelLoader,
                        AgentKind::FallenMaterial => MachineKind::FallenMaterial,
                        _ => MachineKind::HaulTruck,
                    };
                    Some(Footprint {
                        x: p.x,
                        y: p.y,
                        yaw,
                        size: (size.x, size.y),
                        color: kind_color(kind, a.loaded),
                    })
                })
                .collect()
        })
        .unwrap_or_default())
}

/// The colour a region is tinted with, and how strongly.
fn region_tint(kind: RegionKind) -> ([f64; 3], f64) {
    match kind {
        RegionKind::HaulRoad | RegionKind::Intersection => ([96.0, 96.0, 100.0], 1.0),
        RegionKind::Ramp => ([80.0, 88.0, 120.0], 1.0),
        RegionKind::Loading => ([230.0, 190.0, 40.0], 0.7),
        RegionKind::Dumping => ([230.0, 120.0, 40.0], 0.7),
        RegionKind::WorkZone => ([240.0, 60.0, 30.0], 0.8),
        RegionKind::Berm => ([110.0, 80.0, 55.0], 0.6),
        RegionKind::NoGo => ([120.0, 20.0, 20.0], 0.5),
        RegionKind::PitWall => ([150.0, 120.0, 90.0], 0.35),
    }
}

/// The colour a stretch of road in `condition` is tinted with: wet dark
/// blue-grey, muddy brown, loose gravel pale, dry as the road.
fn condition_tint(condition: mineloop_sim::scenario::RoadCondition) -> [f64; 3] {
    use mineloop_sim::scenario::RoadCondition;
    match condition {
        RoadCondition::Dry => [96.0, 96.0, 100.0],
        RoadCondition::Wet => [45.0, 50.0, 70.0],
        RoadCondition::Muddy => [110.0, 70.0, 35.0],
        RoadCondition::LooseGravel => [170.0, 160.0, 140.0],
    }
}

/// Renders `world` with `agents` (and the ego trajectory of `log`, if
/// given, and rings at `marks`: where infractions happened) to `out`.
pub fn render(
    world: &World,
    agents: &[Footprint],
    log: Option<&Path>,
    marks: &[(f64, f64)],
    out: &Path,
) -> Result<(), RenderError> {
    let t = &world.terrain;
    let size = t.size();
    let side = MAX_SIDE.min(t.n);
    let scale = side as f64 / size;
    let mut c = Canvas {
        w: side,
        h: side,
        px: vec![[0, 0, 0]; side * side],
        scale,
        x0: t.x0,
        y1: t.y0 + size,
    };
    let (lo, hi) = t
        .heights
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &h| (a.min(h), b.max(h)));
    let span = (hi - lo).max(1.0) as f64;
    for py in 0..side {
        for px in 0..side {
            let x = t.x0 + (px as f64 + 0.5) / scale;
            let y = c.y1 - (py as f64 + 0.5) / scale;
            let e = t.res;
            let dzdx = (t.height_at(x + e, y) - t.height_at(x - e, y)) / (2.0 * e);
            let dzdy = (t.height_at(x, y + e) - t.height_at(x, y - e)) / (2.0 * e);
            // Lambert shading, sun from the north-west, 45 degrees up.
            let n = [-dzdx, -dzdy, 1.0];
            let len = (n[0] * n[0] + n[1] * n[1] + 1.0f64).sqrt();
            let sun = [-0.5, 0.5, std::f64::consts::FRAC_1_SQRT_2];
            let shade = ((n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2]) / len).clamp(0.0, 1.0);
            let k = (t.height_at(x, y) - lo as f64) / span;
            // Low ground ochre, high ground pale rock.
            let base = [150.0 + 70.0 * k, 110.0 + 80.0 * k, 70.0 + 100.0 * k];
            let l = 0.35 + 0.65 * shade;
            let mut rgb = base.map(|v| v * l);
            if let Some((tint, a)) = world.regions.at(x, y).map(|r| region_tint(r.kind)) {
                for (v, t) in rgb.iter_mut().zip(tint) {
                    *v = *v * (1.0 - a) + t * a * (0.6 + 0.4 * shade);
                }
            }
            // A stretch of road in another condition, tinted by it.
            if let Some(tint) = t.condition_at(x, y).map(condition_tint) {
                for (v, t) in rgb.iter_mut().zip(tint) {
                    *v = *v * 0.3 + t * 0.7 * (0.6 + 0.4 * shade);
                }
            }
            c.px[py * side + px] = rgb.map(|v| v.clamp(0.0, 255.0) as u8);
        }
    }
    // Lane divider, dashed.
    for road in std::iter::once(&world.road).chain(world.junctions.iter().map(|j| &j.crossing)) {
        let divider: Vec<(f64, f64)> = road.points.iter().map(|p| (p.x, p.y)).collect();
        for (i, seg) in divider.chunks(6).enumerate() {
            if i % 2 == 0 {
                c.line(seg, 0.6, [225, 225, 225]);
            }
        }
    }
    // The junctions' turns, green.
    for lane in world.lanes.iter().filter(|l| l.turn.is_some()) {
        let pts: Vec<(f64, f64)> = lane.path.points.iter().map(|p| (p.x, p.y)).collect();
        c.line(&pts, 0.5, [90, 210, 90]);
    }
    let route: Vec<(f64, f64)> = world.route().points.iter().map(|p| (p.x, p.y)).collect();
    c.line(&route, 1.0, [240, 200, 40]);
    // The loading and dumping bays' paths: approach and exit cyan, the
    // reverse into the spot magenta.
    for leg in world.bays.iter().flat_map(|b| &b.legs) {
        let pts: Vec<(f64, f64)> = leg.path.points.iter().map(|p| (p.x, p.y)).collect();
        let rgb = if leg.reverse {
            [230, 50, 200]
        } else {
            [50, 200, 230]
        };
        c.line(&pts, 0.6, rgb);
    }
    // A wheel loader's V between the face and the truck, orange.
    for leg in world.loader.iter().flat_map(|w| &w.paths) {
        let pts: Vec<(f64, f64)> = leg.path.points.iter().map(|p| (p.x, p.y)).collect();
        c.line(&pts, 0.6, [255, 130, 30]);
    }
    for a in agents {
        // Fill the oriented rectangle with dots on a grid finer than a pixel.
        let (l, w) = a.size;
        let step = 0.5 / scale;
        let (cy, sy) = (a.yaw.cos(), a.yaw.sin());
        let mut u = -l / 2.0;
        while u <= l / 2.0 {
            let mut v = -w / 2.0;
            while v <= w / 2.0 {
                c.dot(a.x + u * cy - v * sy, a.y + u * sy + v * cy, 0.5, a.color);
                v += step;
            }
            u += step;
        }
    }
    if let Some(log) = log {
        let traj: Vec<(f64, f64)> = mineloop_recorder::read_messages(log)?
            .iter()
            .filter(|m| m.topic == "/sim/ego")
            .filter_map(|m| decode::<EgoState>(&m.data).ok())
            .filter_map(|e| e.pose.and_then(|p| p.position))
            .map(|p| (p.x, p.y))
            .collect();
        c.line(&traj, 1.6, [220, 30, 30]);
    }
    for &(x, y) in marks {
        let ring: Vec<(f64, f64)> = (0..=48)
            .map(|k| {
                let a = k as f64 / 48.0 * std::f64::consts::TAU;
                (x + 12.0 * a.cos(), y + 12.0 * a.sin())
            })
            .collect();
        c.line(&ring, 2.0, [230, 0, 200]);
    }
    if let (Some(s), Some(g)) = (world.route().points.first(), world.route().points.last()) {
        c.dot(s.x, s.y, 6.0, [40, 200, 60]);
        c.dot(g.x, g.y, 6.0, [40, 90, 230]);
    }
    let werr = |message: String| RenderError::Write {
        path: out.display().to_string(),
        message,
    };
    if let Some(parent) = out.parent()
        && !parent.as_os_str().is_empty()
    {
        std::fs::create_dir_all(parent).map_err(|e| werr(e.to_string()))?;
    }
    let file = std::fs::File::create(out).map_err(|e| werr(e.to_string()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), side as u32, side as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(|e| werr(e.to_string()))?;
    let data: Vec<u8> = c.px.iter().flatten().copied().collect();
    writer
        .write_image_data(&data)
        .map_err(|e| werr(e.to_string()))?;
    writer.finish().map_err(|e| werr(e.to_string()))
}
