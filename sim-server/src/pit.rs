//! An open pit with benched walls and the haul road climbing out of it on a
//! spiral ramp (`[pit]` in a scenario).
//!
//! The route starts on the pit floor: a straight running out through the
//! pit's centre (the loading pad's, when there is one), a bend of 60 m
//! radius that turns it onto the spiral, the ramp at the road's grade
//! (`road.max_grade`, with 40 m vertical curves at its foot and head), and
//! a straight over the rim onto the ground around the pit (the dumping
//! pad's).
//!
//! The ramp is a logarithmic spiral: it keeps a constant angle φ to the
//! circles around the pit's centre, so its distance ρ from the centre grows
//! by sin φ per metre along it while its height grows by the grade g. It
//! therefore lies on the cone z = k (ρ − ρ₀) with k = g / sin φ. The pit's
//! walls are that cone cut into benches: flat catch benches
//! `bench_width_m` wide and faces `bench_height_m` high at
//! `face_angle_deg`, so k = H / (W + H / tan(face)), the wall's overall
//! slope. Where the benched cone meets the natural ground is the rim. The
//! road is cut into the wall: the highwall rises beyond its outer berm and
//! the ground drops to the bench below beyond its inner one.

use std::f64::consts::{FRAC_PI_2, TAU};

use rand::Rng;

use crate::scenario::PitSpec;

/// Radius of the bend from the floor straight onto the spiral (m).
const BEND_RADIUS_M: f64 = 60.0;
/// Length of the vertical curves at the ramp's foot and head, over which
/// the grade changes linearly between level and the ramp's grade (m).
pub const VERTICAL_CURVE_M: f64 = 40.0;
/// The floor straight and the straight past the rim, without a pad (m).
const STRAIGHT_M: f64 = 40.0;
/// Shortest distance over which the road's cut blends into the benched
/// walls (m), so the highwall stands steep beside the road
/// ([`Pit::cut_blend_m`] lengthens it to keep the cut no steeper than the
/// faces).
const WALL_BLEND_M: f64 = 4.0;
/// Distance over which that blend widens to the road's usual one on the
/// floor and outside the rim (m).
const BLEND_WIDENS_M: f64 = 30.0;

/// The pit's shape: where its floor ends and how its benched walls rise.
#[derive(Clone, Debug, PartialEq)]
pub struct Pit {
    /// World position of the centre (m).
    pub centre: [f64; 2],
    /// Radius at which the walls start rising from the floor (m).
    pub floor_radius: f64,
    /// Floor to rim along the ramp (m).
    pub depth: f64,
    /// The wall's overall slope k (rise over run).
    pub slope: f64,
    /// Bench (face) height (m).
    pub bench_height: f64,
    /// Horizontal run of one bench and its face (m).
    pub period: f64,
    /// Horizontal run of a face (m).
    pub face_run: f64,
}

impl Pit {
    /// Radius at which the walls reach the ramp's head (m); the rim, where
    /// the natural ground is level with it.
    pub fn rim_radius(&self) -> f64 {
        self.floor_radius + self.depth / self.slope
    }

    /// Radius of the toe of the lowest face, where the floor ends (m):
    /// the steps start half a bench out (see [`Pit::wall_z`]).
    pub fn floor_toe_radius(&self) -> f64 {
        self.floor_radius + (self.period - self.face_run) / 2.0
    }

    /// Distance from the centre (m).
    pub fn radius_of(&self, x: f64, y: f64) -> f64 {
        (x - self.centre[0]).hypot(y - self.centre[1])
    }

    /// Height of the benched walls at a point, the floor at 0 (m); it keeps
    /// rising past the rim, where the natural ground cuts it off.
    pub fn wall_z(&self, x: f64, y: f64) -> f64 {
        let bench = self.period - self.face_run;
        // Half a bench in, so the steps straddle the ramp's cone.
        let u = self.radius_of(x, y) - self.floor_radius + bench / 2.0;
        if u <= 0.0 {
            return 0.0;
        }
        let i = (u / self.period).floor();
        let w = u - i * self.period;
        (i * self.bench_height + self.bench_height * ((w - bench) / self.face_run).clamp(0.0, 1.0))
            .max(0.0)
    }

    /// Distance over which the road's cut must blend into wall `rise`
    /// above or below the road (m) to stand no steeper than the faces:
    /// smoothstep's steepest slope is 1.5 times its mean, and the faces
    /// the blend runs across add theirs, so twice the faces' run for the
    /// rise. (The rise grows with the distance from the road, but by the
    /// wall's overall slope, so the blend still ends; the world caps it at
    /// the road's usual blend besides.)
    pub fn cut_blend_m(&self, rise: f64) -> f64 {
        2.0 * rise.abs() * self.face_run / self.bench_height
    }

    /// Distance over which the road's cut blends into the ground at a
    /// point (m): short on the walls, the road's usual `outside` on the
    /// floor and past the rim, widening between.
    pub fn blend_m(&self, x: f64, y: f64, outside: f64) -> f64 {
        let rho = self.radius_of(x, y);
        let from_walls = (self.floor_radius - BLEND_WIDENS_M / 2.0 - rho)
            .max(rho - self.rim_radius())
            .max(0.0);
        WALL_BLEND_M + (outside - WALL_BLEND_M) * (from_walls / BLEND_WIDENS_M).min(1.0)
    }
}

/// A point of the pit road's centreline, before it becomes a route point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Station {
    /// World x (m), with the pit centred on the origin.
    pub x: f64,
    /// World y (m).
    pub y: f64,
    /// Height above the floor (m).
    pub z: f64,
    /// Heading (rad).
    pub heading: f64,
    /// Grade at this point (rise over run, positive uphill along the
    /// route).
    pub grade: f64,
}

/// The centreline of the pit road climbing out of the pit, `spacing` metres
/// between points and `length` long, and the pit it climbs. The floor
/// straight is `floor_straight` metres (at least 40) and the road past the
/// rim at least `exit_straight`. The seed picks the direction of the floor
/// straight and whether the spiral turns clockwise or anticlockwise.
pub fn centreline(
    spec: &PitSpec,
    grade: f64,
    length: f64,
    spacing: f64,
    straights: (f64, f64),
    rng: &mut impl Rng,
) -> Result<(Vec<Station>, Pit), String> {
    let (floor_straight, exit_straight) =
        (straights.0.max(STRAIGHT_M), straights.1.max(STRAIGHT_M));
    let face_run = spec.bench_height_m / spec.face_angle_deg.to_radians().tan();
    let period = spec.bench_width_m + face_run;
    let slope = spec.bench_height_m / period;
    let sin_phi = grade / slope;
    if !(grade > 0.0 && sin_phi < 0.5) {
        return Err(format!(
            "a ramp of road.max_grade = {grade} cannot climb walls of overall slope {slope:.3} \
             (pit.bench_height_m over pit.bench_width_m plus the face's run) at a spiral: \
             the grade must be positive and under half the slope"
        ));
    }
    let phi = sin_phi.asin();
    let h0: f64 = rng.random_range(0.0..TAU);
    let turn: f64 = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    // The ramp's rise takes depth / grade at the full grade, plus half of
    // each vertical curve.
    let ramp_len = spec.depth_m / grade + VERTICAL_CURVE_M;
    let n = (length / spacing).round() as usize + 1;
    let mut out = Vec::with_capacity(n);
    // Floor straight, centred on the pit's centre, then the bend.
    let (mut x, mut y) = (
        -floor_straight / 2.0 * h0.cos(),
        -floor_straight / 2.0 * h0.sin(),
    );
    let mut h = h0;
    // The spiral's heading at a point: φ off the circle around the centre,
    // outwards.
    let spiral = |x: f64, y: f64| y.atan2(x) + turn * (FRAC_PI_2 - phi);
    // Where the bend meets the spiral and the ramp ends (route distance).
    let mut ramp_from: Option<f64> = None;
    let mut floor_radius = 0.0;
    let mut exit: Option<f64> = None;
    let mut z = 0.0;
    // The grade `s` metres along the route: level until the ramp, then
    // rising linearly to the full grade over the foot's vertical curve and
    // back down over the head's.
    let grade_at = |ramp_from: Option<f64>, s: f64| match ramp_from {
        Some(r0) => {
            let u = s - r0;
            grade
                * (u / VERTICAL_CURVE_M).clamp(0.0, 1.0)
                * ((ramp_len - u) / VERTICAL_CURVE_M).clamp(0.0, 1.0)
        }
        None => 0.0,
    };
    for i in 0..n {
        let s = i as f64 * spacing;
        let on_spiral = ramp_from.is_some() && exit.is_none();
        if on_spiral {
            h = spiral(x, y);
        } else if ramp_from.is_none() && s > floor_straight {
            // The bend: turning until the heading is the spiral's.
            let off = wrap(turn * (h - spiral(x, y)));
            if off >= 0.0 {
                ramp_from = Some(s);
                floor_radius = x.hypot(y) + VERTICAL_CURVE_M / 2.0 * sin_phi;
                h = spiral(x, y);
            } else if s - floor_straight > 2.0 * BEND_RADIUS_M * std::f64::consts::PI {
                return Err("the bend from the pit floor onto the ramp does not close".into());
            }
        }
        let g = grade_at(ramp_from, s);
        if let Some(r0) = ramp_from
            && exit.is_none()
            && s - r0 >= ramp_len
        {
            exit = Some(s);
        }
        out.push(Station {
            x,
            y,
            z,
            heading: h,
            grade: g,
        });
        // Step, second-order: the heading half a step on.
        let hm = if exit.is_none() && ramp_from.is_some() {
            spiral(x + 0.5 * spacing * h.cos(), y + 0.5 * spacing * h.sin())
        } else if ramp_from.is_none() && s >= floor_straight {
            h += turn * spacing / BEND_RADIUS_M;
            h - turn * 0.5 * spacing / BEND_RADIUS_M
        } else {
            h
        };
        x += spacing * hm.cos();
        y += spacing * hm.sin();
        // The grade half a step on, for the height.
        z += spacing * grade_at(ramp_from, s + 0.5 * spacing);
    }
    let needed = |at: f64| at + exit_straight;
    match exit {
        Some(e) if needed(e) <= length + 1e-6 => {}
        Some(e) => return Err(too_short(length, needed(e))),
        None => {
            let base = ramp_from.map_or(length + ramp_len, |r| r + ramp_len);
            return Err(too_short(length, needed(base)));
        }
    }
    // The route's height at the ramp's head is the pit's depth (to the
    // integration's error, under a millimetre).
    let pit = Pit {
        centre: [0.0, 0.0],
        floor_radius,
        depth: spec.depth_m,
        slope,
        bench_height: spec.bench_height_m,
        period,
        face_run,
    };
    Ok((out, pit))
}

fn too_short(length: f64, needed: f64) -> String {
    format!(
        "road.length_m = {length} is too short for the pit: its floor straight, bend, ramp and \
         the straight past the rim need {:.0} m",
        needed.ceil()
    )
}

/// An angle wrapped to (−π, π].
pub(crate) fn wrap(a: f64) -> f64 {
    let a = a.rem_euclid(TAU);
    if a > std::f64::consts::PI { a - TAU } else { a }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;

    use super::*;
    use crate::scenario::Scenario;
    use crate::world::{RoutePoint, World, generate, road_reach};

    fn pit_world(seed: u64) -> (Scenario, World) {
        let scn = Scenario::load("open-pit").expect("builtin");
        let w = generate(&scn, seed).expect("world");
        (scn, w)
    }

    fn grades(road: &[RoutePoint]) -> Vec<f64> {
        road.windows(2)
            .map(|p| (p[1].z - p[0].z) / (p[1].s - p[0].s))
            .collect()
    }

    /// A stretch of a ray out of the pit's centre that is all face or all
    /// bench.
    #[derive(Clone, Copy, Debug)]
    struct Run {
        steep: bool,
        from: f64,
        to: f64,
        h_from: f64,
        h_to: f64,
        steepest: f64,
    }

    /// Faces (rise from bench to bench, steepest slope) and benches (width)
    /// met along a ray out of the pit's centre, from the floor to two
    /// benches short of the rim: those with a whole run on either side, off
    /// the road's cut.
    fn steps_along(w: &World, pit: &Pit, angle: f64) -> (Vec<(f64, f64)>, Vec<f64>) {
        const STEP: f64 = 0.25;
        let widest = w
            .road
            .points
            .iter()
            .map(|p| p.half_width)
            .fold(0.0, f64::max);
        // Past the road's cut, which blends into the walls over up to the
        // road's usual blend.
        let clear = road_reach(widest) + crate::world::BLEND_M;
        let at = |rho: f64| {
            let (x, y) = (
                pit.centre[0] + rho * angle.cos(),
                pit.centre[1] + rho * angle.sin(),
            );
            let off_road = w.road.project(x, y, None).lateral.abs() >= clear;
            off_road.then(|| w.terrain.height_at(x, y))
        };
        // Runs, with None where the road breaks them.
        let mut runs: Vec<Option<Run>> = vec![None];
        let mut rho = pit.floor_radius;
        let mut prev = at(rho);
        while rho + STEP < pit.rim_radius() - 2.0 * pit.period {
            let next = at(rho + STEP);
            match (prev, next) {
                (Some(a), Some(b)) => {
                    let slope = (b - a) / STEP;
                    let steep = slope > 0.3;
                    match runs.last_mut() {
                        Some(Some(r)) if r.steep == steep => {
                            (r.to, r.h_to, r.steepest) = (rho + STEP, b, r.steepest.max(slope));
                        }
                        _ => runs.push(Some(Run {
                            steep,
                            from: rho,
                            to: rho + STEP,
                            h_from: a,
                            h_to: b,
                            steepest: slope,
                        })),
                    }
                }
                _ => runs.push(None),
            }
            prev = next;
            rho += STEP;
        }
        runs.push(None);
        let (mut faces, mut benches) = (Vec::new(), Vec::new());
        for win in runs.windows(3) {
            let (Some(a), Some(b), Some(c)) = (win[0], win[1], win[2]) else {
                continue;
            };
            if b.steep {
                faces.push((c.h_from - a.h_to, b.steepest));
            } else {
                benches.push(b.to - b.from);
            }
        }
        (faces, benches)
    }

    #[test]
    fn the_ramp_spirals_from_the_floor_to_the_rim_at_its_grade_between_berms_over_many_seeds() {
        let mut turned_each_way = [false, false];
        for seed in 0..8 {
            let (scn, w) = pit_world(seed);
            let spec = scn.pit.as_ref().expect("pit");
            let g = scn.road.max_grade;
            assert!((0.08..=0.10).contains(&g), "a realistic ramp grade: {g}");
            let road = &w.road.points;
            let last = road.last().expect("points");
            assert!(road[0].z.abs() < 1e-9, "starts on the floor: {}", road[0].z);
            assert!(
                (last.z - spec.depth_m).abs() < 0.01,
                "seed {seed}: ends at the rim: {}",
                last.z
            );
            // Level on the floor and past the rim, the grade between, and
            // the grade itself all the way up but for the vertical curves.
            let gr = grades(road);
            assert!(
                gr.iter().all(|&x| (-1e-9..=g + 1e-6).contains(&x)),
                "seed {seed}: a grade outside 0..{g}"
            );
            let steady = gr.iter().filter(|&&x| (x - g).abs() < 1e-6).count() as f64;
            let expected = spec.depth_m / g - VERTICAL_CURVE_M;
            assert!(
                (steady - expected).abs() <= 2.0,
                "seed {seed}: {steady} m at {g} (expected {expected:.0})"
            );
            // A spiral: the ramp turns one way through most of a circle.
            let turned: f64 = road
                .windows(2)
                .zip(&gr)
                .filter(|(_, g)| **g > 0.0)
                .map(|(p, _)| wrap(p[1].heading - p[0].heading))
                .sum();
            assert!(turned.abs() > 1.5 * PI, "seed {seed}: turned {turned}");
            turned_each_way[usize::from(turned > 0.0)] = true;
            // The ramp lies on the ground, its berms half a tyre high on
            // both sides, the highwall rising past its outer berm and the
            // drop to the bench below past its inner one.
            let half_tyre = f64::from(crate::vehicle::TruckSpec::default().wheel_radius_m);
            let pit = w.pit.as_ref().expect("pit");
            let (mut ramp, mut middle) = (0, 0);
            for (p, g) in road.iter().zip(&gr).step_by(10) {
                let h = |lateral: f64| {
                    let [x, y] = p.beside(lateral);
                    w.terrain.height_at(x, y)
                };
                // The berm's crest and the ground past it, from this
                // point's carriageway (widened on the curves).
                let crest = road_reach(p.half_width) - 2.5;
                let past = road_reach(p.half_width) + WALL_BLEND_M + 6.0;
                assert!(
                    (h(0.0) - p.z).abs() < 0.05,
                    "seed {seed} s {}: road {} vs ground {}",
                    p.s,
                    p.z,
                    h(0.0)
                );
                if *g < 0.5 * scn.road.max_grade {
                    continue;
                }
                ramp += 1;
                // The walls stand a bench above and below the ramp but for
                // its foot, near the floor, and its head, near the rim (the
                // natural ground around the pit lies within the relief of
                // the rim's height).
                let head = spec.depth_m - spec.bench_height_m - scn.terrain.relief_m;
                let between = (spec.bench_height_m..head).contains(&p.z);
                for side in [1.0, -1.0] {
                    // The crest's highest point, between the grid's nodes.
                    let top = (-4..=4)
                        .map(|k| h(side * (crest + 0.25 * f64::from(k))))
                        .fold(f64::MIN, f64::max);
                    assert!(
                        top >= p.z + half_tyre,
                        "seed {seed} s {}: berm {top} over the road {} (half a tyre: {half_tyre} m)",
                        p.s,
                        p.z
                    );
                }
                let [lx, ly] = p.beside(1.0);
                let inner = if pit.radius_of(lx, ly) < pit.radius_of(p.x, p.y) {
                    1.0
                } else {
                    -1.0
                };
                if between {
                    middle += 1;
                    assert!(
                        h(-inner * past) > p.z + 3.0 && h(inner * past) < p.z - 3.0,
                        "seed {seed} s {}: the road at {:.1} m between {:.1} m outside and {:.1} m inside",
                        p.s,
                        p.z,
                        h(-inner * past),
                        h(inner * past)
                    );
                }
            }
            assert!(
                ramp > 80 && middle > 50,
                "seed {seed}: {ramp} ramp stations, {middle} between"
            );
        }
        assert_eq!(
            turned_each_way,
            [true, true],
            "spirals both ways over the seeds"
        );
    }

    #[test]
    fn each_pad_lies_on_a_straight_going_up_or_down_with_one_pad() {
        let (base, _) = pit_world(2);
        for (ramp, load) in [
            (crate::scenario::RampDirection::Ascent, true),
            (crate::scenario::RampDirection::Descent, true),
            (crate::scenario::RampDirection::Descent, false),
        ] {
            let mut scn = base.clone();
            scn.road.ramp = ramp;
            // One pad: the loading area at the start or the dumping area at
            // the end.
            let pad = if load {
                scn.dumping_area = None;
                scn.loading_area.clone()
            } else {
                scn.loading_area = None;
                scn.dumping_area.clone()
            }
            .expect("pad");
            let w = generate(&scn, 2).expect("world");
            let road = &w.road.points;
            let (first, last) = (road[0], *road.last().expect("points"));
            let depth = scn.pit.as_ref().expect("pit").depth_m;
            let (top, bottom) = match ramp {
                crate::scenario::RampDirection::Ascent => (last.z, first.z),
                crate::scenario::RampDirection::Descent => (first.z, last.z),
            };
            assert!(
                (top - depth).abs() < 0.01 && bottom.abs() < 1e-6,
                "{ramp:?}"
            );
            // The pad and its taper, less the route's stand-off from the
            // face or the dump edge, run straight.
            let len = pad.length_m + 20.0 - 20.0;
            let stretch: Vec<&RoutePoint> = if load {
                road.iter().take_while(|p| p.s <= len).collect()
            } else {
                road.iter()
                    .rev()
                    .take_while(|p| last.s - p.s <= len)
                    .collect()
            };
            let h0 = stretch[0].heading;
            assert!(
                stretch.iter().all(|p| wrap(p.heading - h0).abs() < 1e-6),
                "{ramp:?} load {load}: the pad bends"
            );
        }
    }

    #[test]
    fn the_walls_step_down_in_benches_and_faces_of_the_scenarios_size() {
        let (scn, w) = pit_world(3);
        let spec = scn.pit.as_ref().expect("pit");
        let pit = w.pit.as_ref().expect("pit");
        let (mut faces, mut benches) = (Vec::new(), Vec::new());
        for i in 0..36 {
            let (f, b) = steps_along(&w, pit, TAU * f64::from(i) / 36.0);
            faces.extend(f);
            benches.extend(b);
        }
        assert!(
            faces.len() >= 20 && benches.len() >= 20,
            "{} faces, {} benches",
            faces.len(),
            benches.len()
        );
        let steep = spec.face_angle_deg.to_radians().tan();
        for &(rise, slope) in &faces {
            assert!(
                (rise - spec.bench_height_m).abs() < 0.3,
                "a face {rise:.2} m high: {faces:?}"
            );
            assert!(
                slope > 0.6 * steep && slope < 1.2 * steep,
                "a face {slope:.2} steep: {faces:?}"
            );
        }
        // The grid's bilinear corners at the faces' toe and crest take
        // about half a node each off the flat that is measured.
        let flat = spec.bench_width_m - w.terrain.res;
        for &b in &benches {
            assert!(
                (b - flat).abs() < 1.0,
                "a bench {b:.2} m wide (flat {flat:.2} expected): {benches:?}"
            );
        }
    }

    /// The benched walls are a closed region from the lowest face's toe
    /// to the rim; the ramp cut into them, and its berms, stay what they
    /// were, and the floor and the ground past the rim are not wall.
    /// The road's cut into the benched walls stands no steeper than the
    /// faces do: the steepest step between neighbouring terrain nodes in
    /// the pit, beyond the loading face at the route's start, is the
    /// faces' own (it was 9.7 with the cut blended over a fixed 4 m).
    #[test]
    fn nothing_in_the_pit_is_steeper_than_its_faces_over_many_seeds() {
        for seed in 1..=4 {
            let (scn, w) = pit_world(seed);
            let spec = scn.pit.as_ref().expect("pit");
            let steep = spec.face_angle_deg.to_radians().tan();
            let (t, pit) = (&w.terrain, w.pit.as_ref().expect("pit"));
            let start = w.road.points[0];
            let mut worst = (0.0f64, 0.0, 0.0);
            for iy in 0..t.n - 1 {
                for ix in 0..t.n - 1 {
                    let (x, y) = (t.x0 + ix as f64 * t.res, t.y0 + iy as f64 * t.res);
                    if (x - start.x).hypot(y - start.y) < 90.0
                        || pit.radius_of(x, y) > pit.rim_radius() + 20.0
                    {
                        continue;
                    }
                    let h = t.node(ix, iy);
                    let step = (t.node(ix + 1, iy) - h)
                        .abs()
                        .max((t.node(ix, iy + 1) - h).abs())
                        / t.res;
                    if step > worst.0 {
                        worst = (step, x, y);
                    }
                }
            }
            assert!(
                worst.0 <= 1.2 * steep,
                "seed {seed}: a step of {:.2} at ({:.0}, {:.0}); the faces are {steep:.2}",
                worst.0,
                worst.1,
                worst.2
            );
        }
    }

    #[test]
    fn the_walls_are_a_pit_wall_region_that_the_ramp_cuts_through() {
        use crate::regions::RegionKind;
        for seed in [2, 5] {
            let (_, w) = pit_world(seed);
            let pit = w.pit.as_ref().expect("pit");
            let (toe, rim) = (pit.floor_toe_radius(), pit.rim_radius());
            assert!(toe > pit.floor_radius && rim > toe + 50.0, "{toe} {rim}");
            let (mut wall, mut road, mut inside) = (0, 0, 0);
            for i in 0..36 {
                let a = TAU * f64::from(i) / 36.0;
                let mut rho = 0.0;
                while rho < rim + 40.0 {
                    let (x, y) = (pit.centre[0] + rho * a.cos(), pit.centre[1] + rho * a.sin());
                    let r = w.regions.at(x, y);
                    let is_wall = r.is_some_and(|r| r.kind == RegionKind::PitWall);
                    if rho < toe - 0.5 || rho > rim + 0.5 {
                        assert!(
                            !is_wall,
                            "seed {seed}: wall at {rho:.1} m ({toe:.1} to {rim:.1})"
                        );
                    } else if rho > toe + 0.5 && rho < rim - 0.5 {
                        inside += 1;
                        // The spiral passes a ray more than once: the
                        // nearest of all its points.
                        let pr = w.road.project(x, y, None);
                        let p = w.road.points[pr.index];
                        if pr.lateral.abs() < p.half_width - 0.5 {
                            // On the ramp's carriageway: the road decides.
                            road += 1;
                            assert!(
                                r.is_some_and(|r| r.kind.traversable()),
                                "seed {seed}: the ramp at {rho:.1} m is {r:?}"
                            );
                        } else if r.is_none_or(|r| r.kind == RegionKind::PitWall) {
                            assert!(is_wall, "seed {seed}: no region on the wall at {rho:.1} m");
                            wall += 1;
                        }
                    }
                    rho += 1.0;
                }
            }
            assert!(!RegionKind::PitWall.traversable());
            assert!(
                road > 100 && wall > inside / 2,
                "{road} on the ramp, {wall} of {inside} wall"
            );
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_pit_and_bad_pits_are_refused_naming_the_field() {
        let (scn, a) = pit_world(5);
        let b = generate(&scn, 5).expect("world");
        let c = generate(&scn, 6).expect("world");
        assert_eq!(a.terrain.heights, b.terrain.heights);
        assert_eq!(a.pit, b.pit);
        assert_ne!(a.road.points, c.road.points);
        // Too short a road for the pit's ramp names the length it needs.
        let mut short = scn.clone();
        short.road.length_m = 900.0;
        let e = generate(&short, 5).expect_err("too short").to_string();
        assert!(
            e.contains("road.length_m = 900 is too short for the pit"),
            "{e}"
        );
        // Walls too steep for the grade wind the ramp onto itself.
        let mut steep = scn.clone();
        let p = steep.pit.as_mut().expect("pit");
        (p.bench_height_m, p.bench_width_m, p.face_angle_deg) = (30.0, 3.0, 85.0);
        let e = generate(&steep, 5).expect_err("overlap").to_string();
        assert!(e.contains("runs") && e.contains("from itself"), "{e}");
        // A grade the walls cannot carry.
        let mut flat = scn.clone();
        let p = flat.pit.as_mut().expect("pit");
        (p.bench_height_m, p.bench_width_m) = (5.0, 40.0);
        let e = generate(&flat, 5).expect_err("too gentle").to_string();
        assert!(e.contains("cannot climb walls"), "{e}");
        // The file's own checks.
        let text = scn.to_toml();
        for (from, to, field) in [
            ("depth_m = 80.0", "depth_m = 5.0", "pit.depth_m"),
            (
                "face_angle_deg = 70.0",
                "face_angle_deg = 90.0",
                "pit.face_angle_deg",
            ),
            ("max_grade = 0.09", "max_grade = 0.2", "road.max_grade"),
        ] {
            assert!(text.contains(from), "{text}");
            let e = Scenario::parse(&text.replace(from, to), "t.toml").expect_err(field);
            assert!(e.to_string().contains(field), "{e}");
        }
        let crossing = format!("{text}\n[junction]\ns_m = 400.0\n");
        let e = Scenario::parse(&crossing, "t.toml").expect_err("junction");
        assert!(e.to_string().contains("cannot cross a pit"), "{e}");
    }
}
