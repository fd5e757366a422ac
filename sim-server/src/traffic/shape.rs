//! What each kind of machine looks like: a handful of boxes inside its
//! bounding box, in proportions taken from the real machines of the table
//! in `sim-server/README.md` (a 793-class haul truck's 3.5 m tyres, dump body
//! and canopy over the cab; a pickup's cabin and buggy-whip flag; a face
//! shovel's tracks, house, raised boom, stick and dipper; a wheel loader's
//! articulated frame, cab and bucket). The cameras draw the parts, the
//! LiDAR and the physics see them (each machine's collider is their
//! compound), and the occupancy ground truth fills them; the ground-truth
//! boxes stay the bounding box, as in nuScenes.

use rapier3d::prelude::*;

use super::MachineKind;

/// One box of a machine's shape, in the frame of its bounding box (x
/// forward, y left, z up, origin at the box's centre).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Part {
    /// Centre (m).
    pub centre: [f32; 3],
    /// Half extents (m).
    pub half: [f32; 3],
    /// What the part is made of, for its colour.
    pub look: Look,
}

impl Part {
    /// The part's pose (its centre) on a machine whose box stands at
    /// `machine` (world_from_box).
    pub fn pose_on(&self, machine: Pose) -> Pose {
        machine * Pose::from_translation(Vector::from_array(self.centre))
    }
}

/// The colour class of a part.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Look {
    /// The machine's paint ([`super::display_color`]).
    Paint,
    /// Tyres and tracks.
    Rubber,
    /// Frame, bucket and dipper steel.
    Steel,
    /// Cab windows.
    Glass,
    /// The load in a truck's body.
    Load,
    /// A light vehicle's flag and beacon.
    Signal,
    /// A cone's reflective band.
    White,
}

impl Look {
    /// Display colour (sRGB, 0 to 1) of a part of a machine painted
    /// `paint`.
    pub fn color(self, paint: [f32; 3]) -> [f32; 3] {
        match self {
            Look::Paint => paint,
            Look::Rubber => [0.07, 0.07, 0.07],
            Look::Steel => [0.22, 0.22, 0.23],
            Look::Glass => [0.12, 0.15, 0.19],
            Look::Load => [0.5, 0.42, 0.34],
            Look::Signal => [1.0, 0.45, 0.0],
            Look::White => [0.95, 0.95, 0.95],
        }
    }
}

/// A part spanning fractions of the bounding box: x and y from -0.5 to
/// 0.5 of the length and width, z from 0 (bottom) to 1 (top) of the
/// height.
type Span = ([f32; 2], [f32; 2], [f32; 2], Look);

/// The parts of a machine of `kind`, `loaded` or not, with bounding box
/// `length` x `width` x `height` (m).
pub fn parts(kind: MachineKind, loaded: bool, length: f32, width: f32, height: f32) -> Vec<Part> {
    use Look::*;
    let spans: Vec<Span> = match kind {
        MachineKind::HaulTruck | MachineKind::BrokenDownTruck => {
            let mut v = vec![
                // Front tyres and the rear duals.
                ([0.17, 0.43], [0.28, 0.5], [0.0, 0.52], Rubber),
                ([0.17, 0.43], [-0.5, -0.28], [0.0, 0.52], Rubber),
                ([-0.4, -0.14], [0.18, 0.5], [0.0, 0.52], Rubber),
                ([-0.4, -0.14], [-0.5, -0.18], [0.0, 0.52], Rubber),
                ([-0.45, 0.42], [-0.18, 0.18], [0.18, 0.45], Steel),
                // Engine and radiator, the deck, the cab on the left.
                ([0.25, 0.5], [-0.26, 0.26], [0.25, 0.6], Paint),
                ([0.2, 0.5], [-0.5, 0.5], [0.55, 0.6], Paint),
                ([0.24, 0.42], [0.18, 0.48], [0.6, 0.82], Glass),
                // The dump body and its canopy over the cab.
                ([-0.5, 0.18], [-0.5, 0.5], [0.5, 0.9], Paint),
                ([0.18, 0.5], [-0.5, 0.5], [0.86, 0.92], Paint),
            ];
            if loaded {
                v.push(([-0.42, 0.12], [-0.42, 0.42], [0.9, 1.0], Load));
            }
            v
        }
        MachineKind::LightVehicle => vec![
            ([0.22, 0.42], [0.3, 0.5], [0.0, 0.38], Rubber),
            ([0.22, 0.42], [-0.5, -0.3], [0.0, 0.38], Rubber),
            ([-0.4, -0.2], [0.3, 0.5], [0.0, 0.38], Rubber),
            ([-0.4, -0.2], [-0.5, -0.3], [0.0, 0.38], Rubber),
            ([-0.5, 0.5], [-0.48, 0.48], [0.15, 0.5], Paint),
            ([-0.12, 0.3], [-0.45, 0.45], [0.5, 0.8], Glass),
            ([-0.12, 0.3], [-0.45, 0.45], [0.8, 0.86], Paint),
            // The beacon on the roof and the buggy whip's flag.
            ([0.05, 0.12], [-0.08, 0.08], [0.86, 0.92], Signal),
            ([-0.49, -0.46], [0.4, 0.46], [0.5, 1.0], Signal),
        ],
        MachineKind::Excavator => vec![
            ([-0.45, 0.45], [0.28, 0.5], [0.0, 0.18], Rubber),
            ([-0.45, 0.45], [-0.5, -0.28], [0.0, 0.18], Rubber),
            ([-0.3, 0.3], [-0.28, 0.28], [0.1, 0.25], Steel),
            // The house with its counterweight, the cab, the raised boom,
            // the stick and the dipper.
            ([-0.5, 0.15], [-0.45, 0.45], [0.25, 0.6], Paint),
            ([0.05, 0.25], [0.15, 0.45], [0.45, 0.72], Glass),
            ([0.1, 0.4], [-0.08, 0.08], [0.45, 1.0], Paint),
            ([0.35, 0.48], [-0.07, 0.07], [0.3, 0.95], Paint),
            ([0.38, 0.5], [-0.2, 0.2], [0.2, 0.45], Steel),
        ],
        MachineKind::WheelLoader => vec![
            ([0.06, 0.24], [0.3, 0.5], [0.0, 0.5], Rubber),
            ([0.06, 0.24], [-0.5, -0.3], [0.0, 0.5], Rubber),
            ([-0.36, -0.18], [0.3, 0.5], [0.0, 0.5], Rubber),
            ([-0.36, -0.18], [-0.5, -0.3], [0.0, 0.5], Rubber),
            // The rear frame with the engine, the front frame, the cab, the
            // lift arms and the bucket.
            ([-0.5, -0.05], [-0.3, 0.3], [0.2, 0.6], Paint),
            ([-0.05, 0.3], [-0.22, 0.22], [0.2, 0.42], Paint),
            ([-0.12, 0.05], [-0.3, 0.3], [0.5, 0.95], Glass),
            ([-0.12, 0.05], [-0.3, 0.3], [0.95, 1.0], Paint),
            ([0.25, 0.4], [-0.3, 0.3], [0.3, 0.45], Paint),
            ([0.38, 0.5], [-0.5, 0.5], [0.05, 0.35], Steel),
        ],
        MachineKind::Cone => vec![
            ([-0.5, 0.5], [-0.5, 0.5], [0.0, 0.08], Paint),
            ([-0.3, 0.3], [-0.3, 0.3], [0.08, 0.5], Paint),
            ([-0.2, 0.2], [-0.2, 0.2], [0.5, 0.7], White),
            ([-0.12, 0.12], [-0.12, 0.12], [0.7, 1.0], Paint),
        ],
        MachineKind::Boulder => vec![
            ([-0.5, 0.3], [-0.45, 0.5], [0.0, 0.75], Paint),
            ([-0.2, 0.5], [-0.5, 0.2], [0.0, 1.0], Paint),
        ],
        MachineKind::FallenMaterial => vec![
            ([-0.5, 0.5], [-0.5, 0.5], [0.0, 0.4], Paint),
            ([-0.35, 0.35], [-0.35, 0.35], [0.4, 0.75], Paint),
            ([-0.18, 0.18], [-0.2, 0.2], [0.75, 1.0], Paint),
        ],
    };
    let size = [length, width, height];
    spans
        .into_iter()
        .map(|(x, y, z, look)| {
            // z from the bottom: the box's centre is half the height up.
            let z = [z[0] - 0.5, z[1] - 0.5];
            let (lo, hi) = ([x[0], y[0], z[0]], [x[1], y[1], z[1]]);
            Part {
                centre: std::array::from_fn(|k| (lo[k] + hi[k]) / 2.0 * size[k]),
                half: std::array::from_fn(|k| (hi[k] - lo[k]) / 2.0 * size[k]),
                look,
            }
        })
        .collect()
}

/// The compound shape of a machine's parts.
pub fn compound(parts: &[Part]) -> SharedShape {
    SharedShape::compound(
        parts
            .iter()
            .map(|p| {
                (
                    Pose::from_translation(Vector::from_array(p.centre)),
                    SharedShape::cuboid(p.half[0], p.half[1], p.half[2]),
                )
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const KINDS: [MachineKind; 8] = [
        MachineKind::HaulTruck,
        MachineKind::LightVehicle,
        MachineKind::Boulder,
        MachineKind::BrokenDownTruck,
        MachineKind::Cone,
        MachineKind::Excavator,
        MachineKind::WheelLoader,
        MachineKind::FallenMaterial,
    ];

    /// Every part lies inside the bounding box, the parts stand on its
    /// floor and reach its front, back, sides and (loaded, for trucks)
    /// top, so the ground-truth box is the machine's tight bound.
    #[test]
    fn the_parts_fill_their_bounding_box_tightly() {
        for kind in KINDS {
            for loaded in [false, true] {
                let s = kind.spec();
                let size = [s.length_m, s.width_m, s.height_m].map(|v| v as f32);
                let parts = parts(kind, loaded, size[0], size[1], size[2]);
                assert!(parts.len() >= 2, "{kind:?}");
                let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
                for p in &parts {
                    for k in 0..3 {
                        assert!(p.half[k] > 0.0, "{kind:?} {p:?}");
                        lo[k] = lo[k].min(p.centre[k] - p.half[k]);
                        hi[k] = hi[k].max(p.centre[k] + p.half[k]);
                    }
                }
                let top = if matches!(kind, MachineKind::HaulTruck | MachineKind::BrokenDownTruck)
                    && !loaded
                {
                    0.92
                } else {
                    1.0
                };
                for k in 0..3 {
                    let want_hi = if k == 2 {
                        size[2] * (top - 0.5)
                    } else {
                        size[k] / 2.0
                    };
                    assert!(
                        (lo[k] + size[k] / 2.0).abs() < 1e-4,
                        "{kind:?} axis {k}: {lo:?}"
                    );
                    assert!((hi[k] - want_hi).abs() < 1e-4, "{kind:?} axis {k}: {hi:?}");
                }
            }
        }
    }

    /// A ray straight down onto a haul truck's body stops at the body's
    /// top; a ray across the truck between its axles hits the frame at
    /// mid-height and passes under it low down: the compound is the
    /// parts.
    #[test]
    fn the_collider_is_the_parts() {
        let s = MachineKind::HaulTruck.spec();
        let (l, w, h) = (s.length_m as f32, s.width_m as f32, s.height_m as f32);
        let shape = compound(&parts(MachineKind::HaulTruck, false, l, w, h));
        let at = Pose::IDENTITY;
        let down = |x: f32, y: f32| {
            shape
                .cast_ray(
                    &at,
                    &Ray::new(Vector::new(x, y, 10.0), -Vector::Z),
                    20.0,
                    true,
                )
                .map(|t| 10.0 - t)
        };
        // The body's top at 0.9 of the height.
        let top = down(-0.2 * l, 0.0).expect("body");
        assert!((top - (0.9 - 0.5) * h).abs() < 1e-3, "{top}");
        // Sideways under the body, between the frame and the tyres, at
        // body height: nothing but the body above.
        let side = |y: f32, z: f32| {
            shape.cast_ray(
                &at,
                &Ray::new(Vector::new(0.0, y, z), Vector::Y),
                20.0,
                true,
            )
        };
        assert!(
            side(-10.0, (0.3 - 0.5) * h).is_some(),
            "the frame, mid-height"
        );
        assert!(
            side(-10.0, (0.05 - 0.5) * h).is_none(),
            "between the axles, low"
        );
    }
}
