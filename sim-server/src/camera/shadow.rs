//! Machines' shadows: on the ground and on each other.
//!
//! A point is in a machine's shadow where its ray towards the sun passes
//! through the machine's box (an exact ray-box test, so the shadow falls
//! right on slopes, berms and the machines beside it). The renderer finds
//! which boxes may shade a column first: the ground a box can shade lies
//! in the rectangle its corners sweep when cast along the sun onto the
//! ground around it, and only the boxes whose rectangle the column's line
//! of sight crosses are tested, over that stretch of the column only.

use rapier3d::prelude::*;

use super::DrawBox;
use crate::world::Terrain;

/// Longest shadow looked for (m): a sun low enough to cast longer ones
/// has its shadows cut off there.
const MAX_SHADOW_M: f32 = 80.0;
/// The ground a box shades is looked for between this far below the
/// ground under its centre and this far above it (m): downhill and uphill
/// of it.
const BELOW_M: f32 = 10.0;
const ABOVE_M: f32 = 4.0;
/// Below this sun elevation (sine) shadows are left out: they would reach
/// past `MAX_SHADOW_M` anyway.
const MIN_SUN_Z: f32 = 0.03;

/// A box that casts a shadow.
struct Caster {
    /// box_from_world.
    inv: Pose,
    /// Half extents (m).
    half: [f32; 3],
    /// The ground it can shade: min x, min y, max x, max y (world).
    reach: [f32; 4],
    /// Towards the sun, in the box's frame.
    sun: Vector,
}

/// The shadow casters of a frame.
pub(super) struct Shadows {
    casters: Vec<Caster>,
}

/// Where a column's line of sight crosses a caster's reach: the march
/// distances it enters and leaves it, and the caster.
#[derive(Clone, Copy, Debug)]
pub(super) struct Span {
    from: f32,
    to: f32,
    caster: u32,
}

impl Shadows {
    /// The shadows `boxes` cast under the sun towards `sun` (world, unit);
    /// none when `sun` is `None` (night) or too low.
    pub(super) fn new<'a>(
        boxes: impl Iterator<Item = &'a DrawBox>,
        sun: Option<Vector>,
        terrain: &Terrain,
    ) -> Shadows {
        let Some(sun) = sun.filter(|s| s.z >= MIN_SUN_Z) else {
            return Shadows {
                casters: Vec::new(),
            };
        };
        // Horizontal run of the shadow per metre of drop, capped.
        let sun_h = sun.x.hypot(sun.y).max(1e-6);
        let run = |drop: f32| (drop / sun.z).clamp(0.0, MAX_SHADOW_M / sun_h);
        let casters: Vec<Caster> = boxes
            .map(|b| {
                let c = b.pose.translation;
                let ground = terrain.height_at(c.x as f64, c.y as f64) as f32;
                let mut reach = [f32::MAX, f32::MAX, f32::MIN, f32::MIN];
                for k in 0..8 {
                    let s = [k & 1, k & 2, k & 4].map(|bit| if bit == 0 { -1.0 } else { 1.0 });
                    let p =
                        b.pose * Vector::new(s[0] * b.half[0], s[1] * b.half[1], s[2] * b.half[2]);
                    for plane in [ground + ABOVE_M, ground - BELOW_M] {
                        let t = run(p.z - plane);
                        let q = [p.x - sun.x * t, p.y - sun.y * t];
                        reach[0] = reach[0].min(q[0]).min(p.x);
                        reach[1] = reach[1].min(q[1]).min(p.y);
                        reach[2] = reach[2].max(q[0]).max(p.x);
                        reach[3] = reach[3].max(q[1]).max(p.y);
                    }
                }
                let inv = b.pose.inverse();
                Caster {
                    inv,
                    half: b.half,
                    reach,
                    sun: inv.rotation * sun,
                }
            })
            .collect();
        Shadows { casters }
    }

    /// Fills `out` with the casters whose reach the horizontal line from
    /// `o` along the unit `dir` crosses between march distances `near` and
    /// `far`, with the stretch it crosses.
    pub(super) fn along(
        &self,
        o: [f32; 2],
        dir: [f32; 2],
        near: f32,
        far: f32,
        out: &mut Vec<Span>,
    ) {
        out.clear();
        for (k, c) in self.casters.iter().enumerate() {
            let (mut lo, mut hi) = (near, far);
            for axis in 0..2 {
                let (min, max) = (c.reach[axis], c.reach[axis + 2]);
                if dir[axis].abs() < 1e-9 {
                    if o[axis] < min || o[axis] > max {
                        hi = lo - 1.0;
                    }
                    continue;
                }
                let (a, b) = ((min - o[axis]) / dir[axis], (max - o[axis]) / dir[axis]);
                lo = lo.max(a.min(b));
                hi = hi.min(a.max(b));
            }
            if lo <= hi {
                out.push(Span {
                    from: lo,
                    to: hi,
                    caster: k as u32,
                });
            }
        }
    }

    /// Whether the point `p`, `d` metres along a column whose crossings
    /// are `spans`, is in a caster's shadow.
    pub(super) fn shades(&self, spans: &[Span], d: f32, p: Vector) -> bool {
        spans
            .iter()
            .any(|s| s.from <= d && d <= s.to && self.blocks(s.caster as usize, p))
    }

    /// Whether any caster but `skip` shades `p`.
    pub(super) fn shades_except(&self, skip: usize, p: Vector) -> bool {
        self.casters.iter().enumerate().any(|(k, c)| {
            k != skip
                && (c.reach[0]..=c.reach[2]).contains(&p.x)
                && (c.reach[1]..=c.reach[3]).contains(&p.y)
                && self.blocks(k, p)
        })
    }

    /// Whether the ray from `p` towards the sun passes through caster `k`
    /// (slabs in its box frame).
    fn blocks(&self, k: usize, p: Vector) -> bool {
        let c = &self.casters[k];
        let (o, d) = ((c.inv * p).to_array(), c.sun.to_array());
        let (mut lo, mut hi) = (0.0f32, f32::MAX);
        for axis in 0..3 {
            let h = c.half[axis];
            if d[axis].abs() < 1e-9 {
                if o[axis].abs() > h {
                    return false;
                }
                continue;
            }
            let (a, b) = ((-h - o[axis]) / d[axis], (h - o[axis]) / d[axis]);
            lo = lo.max(a.min(b));
            hi = hi.min(a.max(b));
            if lo > hi {
                return false;
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat() -> Terrain {
        Terrain::flat(50)
    }

    /// A 2 m cube standing on flat ground, the sun 45 degrees up in the
    /// west: its shadow covers the 2 m x 2 m square behind it to the east
    /// (x 1 to 3), shrinking to a point 2 m out at the cube's top.
    #[test]
    fn a_box_shades_the_ground_the_sun_ray_crosses_it_from() {
        let cube = DrawBox {
            pose: Pose::from_translation(Vector::new(0.0, 0.0, 1.0)),
            half: [1.0, 1.0, 1.0],
            color: [1.0; 3],
        };
        let sun = Vector::new(-1.0, 0.0, 1.0).normalize();
        let s = Shadows::new([cube].iter(), Some(sun), &flat());
        let ground = |x: f32, y: f32| Vector::new(x, y, 0.01);
        assert!(s.shades_except(usize::MAX, ground(1.5, 0.0)));
        assert!(s.shades_except(usize::MAX, ground(2.9, 0.9)));
        assert!(
            !s.shades_except(usize::MAX, ground(3.1, 0.0)),
            "past the shadow"
        );
        assert!(!s.shades_except(usize::MAX, ground(2.0, 1.1)), "beside it");
        assert!(!s.shades_except(usize::MAX, ground(-1.5, 0.0)), "sunward");
        // Its own caster left out, nothing shades.
        assert!(!s.shades_except(0, ground(1.5, 0.0)));
        // A line of sight along y = 0 from x = -20 crosses its reach
        // around x 1 to 3, so from about 19 m to 23 m; one along y = 20
        // does not.
        let mut spans = Vec::new();
        s.along([-20.0, 0.0], [1.0, 0.0], 1.0, 100.0, &mut spans);
        assert_eq!(spans.len(), 1);
        assert!(spans[0].from <= 21.0 && spans[0].to >= 23.0, "{spans:?}");
        assert!(s.shades(&spans, 21.5, ground(1.5, 0.0)));
        assert!(!s.shades(&spans, 30.0, ground(10.0, 0.0)));
        s.along([-20.0, 20.0], [1.0, 0.0], 1.0, 100.0, &mut spans);
        assert!(spans.is_empty(), "{spans:?}");
        // No shadows at night, nor with the sun on the horizon.
        let night = Shadows::new([cube].iter(), None, &flat());
        assert!(!night.shades_except(usize::MAX, ground(1.5, 0.0)));
        let dusk = Shadows::new(
            [cube].iter(),
            Some(Vector::new(-1.0, 0.0, 0.01).normalize()),
            &flat(),
        );
        assert!(!dusk.shades_except(usize::MAX, ground(1.5, 0.0)));
    }

    /// A yawed box on a slope: the shadow lands where the exact ray test
    /// says, on ground lower than under the box.
    #[test]
    fn a_yawed_box_shades_the_slope_below_it() {
        let mut t = flat();
        // Falling 0.5 m per metre eastwards.
        for iy in 0..t.n {
            for ix in 0..t.n {
                t.heights[iy * t.n + ix] = -0.5 * (ix as f32 - 50.0);
            }
        }
        let cube = DrawBox {
            pose: Pose::from_parts(Vector::new(0.0, 0.0, 1.0), Rotation::from_rotation_z(0.5)),
            half: [1.0, 1.0, 1.0],
            color: [1.0; 3],
        };
        let sun = Vector::new(-1.0, 0.0, 1.0).normalize();
        let s = Shadows::new([cube].iter(), Some(sun), &t);
        // From the ground at x = 3 (z = -1.5) the sun ray rises through
        // the cube's centre height at x = 0.5.
        let p = Vector::new(3.0, 0.0, -1.5 + 0.01);
        assert!(s.shades_except(usize::MAX, p));
        let mut spans = Vec::new();
        s.along([-10.0, 0.0], [1.0, 0.0], 1.0, 100.0, &mut spans);
        assert!(s.shades(&spans, 13.0, p), "{spans:?}");
    }
}
