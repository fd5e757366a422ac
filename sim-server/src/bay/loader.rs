//! A loading bay worked by a wheel loader (`[loading_area] loader =
//! "wheel-loader"`) in place of the face shovel: the loader's two paths and
//! where they meet the trucks' legs.
//!
//! The loader works a V between the face and the truck standing at the
//! spot. Both of its paths start at the V's vertex, where it stops to
//! change direction, facing the face:
//!
//! - `loader-to-face`: straight ahead into the face; the dig point (the
//!   bucket at the face's toe) is its end;
//! - `loader-to-truck`: a quarter turn (on [`LOADER_RADIUS_M`]) to the
//!   truck's side, square to it; the tipping point (the bucket at the
//!   body's side) is its end.
//!
//! A pass backs out of the face to the vertex, drives to the truck, tips,
//! backs to the vertex and drives into the face. The truck's spot lies as
//! far from the pad's edge as the loader's V needs, and the trucks' legs
//! are the shovel bay's (`super::loading`).

use super::{
    Bay, CLEARANCE_M, LOAD_SPOT_S_M, Leg, Manoeuvre, QUARTER_K, Site, boxes_overlap, footprint,
    tightest_radius,
};

/// Radius of the loader's turn to the truck (m): a Cat 994K's articulated
/// frame turns its centre on about 9 m.
pub const LOADER_RADIUS_M: f64 = 9.0;
/// Gap between the loader's box at the tipping point and the truck's side
/// (m): the raised bucket reaches over the body from there.
const TIP_GAP_M: f64 = 0.6;
/// The body's centre lies this far behind the truck's centre (m), over the
/// rear axle.
const BODY_BACK_M: f64 = 2.0;
/// Gap between the loader's box at the dig point and the face's toe (m).
const DIG_GAP_M: f64 = 0.6;
/// Room kept between the loader's box and the pad's edge when the spot is
/// placed (m), beyond [`CLEARANCE_M`].
const EDGE_MARGIN_M: f64 = 0.5;
/// Speed limits on the loader's paths: forwards, and backing (km/h).
pub const FORWARD_KMH: f64 = 9.0;
pub const REVERSE_KMH: f64 = 7.0;
/// Clearance kept between the loader's box and a truck's on the bay's
/// approach or reverse leg (m): closer, the loader and the truck take turns.
const SHARE_CLEARANCE_M: f64 = 1.0;

/// The loader's paths at a loading bay.
#[derive(Clone, Debug)]
pub struct LoaderWork {
    /// `loader-to-face` and `loader-to-truck`, each from the V's vertex,
    /// in the direction the loader faces; `half_width` is half the
    /// loader's width.
    pub paths: [Leg; 2],
    /// Along `loader-to-face` (m): from here to the dig point the loader's
    /// box keeps clear of every truck on the bay's approach and reverse
    /// legs, so the next truck may turn in.
    pub clear_s: f64,
    /// Along `loader-to-truck` (m): backing from the full truck, the loader
    /// is off the exit's way short of here, so the truck may drive out.
    pub release_s: f64,
}

/// The loading bay and the loader's paths; the loader is `(length,
/// width)`. The error names the path or leg that does not fit the pad.
pub(crate) fn loading(site: &Site, loader: (f64, f64)) -> Result<(Bay, LoaderWork), String> {
    let (ll, lw) = loader;
    let (tl, tw) = site.truck;
    // The tipping point lies across from the truck by half the truck, the
    // gap and half the loader; the vertex a turn's radius further out and
    // along. Turning away from the vertex, the loader's rear corner swings
    // out beyond it by at most `swing` (where the corner's distance from
    // the turn's centre, sqrt((R + w/2)^2 + (l/2)^2), lies across): that
    // must stay on the pad.
    let to_tip = tw / 2.0 + TIP_GAP_M + ll / 2.0;
    let swing = (LOADER_RADIUS_M + lw / 2.0).hypot(ll / 2.0) - LOADER_RADIUS_M;
    let flat = {
        let [x, y] = site.at(LOAD_SPOT_S_M, 0.0);
        site.flat[site.road.project(x, y, None).index]
    };
    let spot_lat = flat - CLEARANCE_M - EDGE_MARGIN_M - swing - LOADER_RADIUS_M - to_tip;
    let bay = super::loading(site, &[], spot_lat)?;
    let m = Manoeuvre::new(site, LOAD_SPOT_S_M, spot_lat, 1.0);
    let (along, out) = (m.along, m.out);
    let step = |p: [f64; 2], d_along: f64, d_out: f64| {
        [
            p[0] + d_along * along.cos() + d_out * out.cos(),
            p[1] + d_along * along.sin() + d_out * out.sin(),
        ]
    };
    let tip = step(m.spot, -BODY_BACK_M, to_tip);
    let vertex = step(tip, LOADER_RADIUS_M, LOADER_RADIUS_M);
    let vertex_s = site.road.project(vertex[0], vertex[1], None).s;
    let dig = step(vertex, -(vertex_s - ll / 2.0 - DIG_GAP_M), 0.0);
    let face = along + std::f64::consts::PI;
    let to_truck_h = out + std::f64::consts::PI;
    let mut paths = [
        site.leg(
            "loader-to-face",
            (vertex, face),
            (dig, face),
            1.0 / 3.0,
            false,
        ),
        site.leg(
            "loader-to-truck",
            (vertex, face),
            (tip, to_truck_h),
            QUARTER_K,
            false,
        ),
    ];
    for p in paths.iter_mut().flat_map(|l| l.path.points.iter_mut()) {
        p.half_width = lw / 2.0;
        p.speed_limit = FORWARD_KMH / 3.6;
    }
    let r = tightest_radius(&paths[1].path);
    if r < LOADER_RADIUS_M - 0.5 {
        return Err(format!("loader-to-truck turns on {r:.1} m"));
    }
    let boxes = |leg: &Leg, (l, w): (f64, f64), inflate: f64| -> Vec<[[f64; 2]; 4]> {
        leg.path
            .points
            .iter()
            .map(|p| footprint(p.x, p.y, p.heading, l + inflate, w + inflate))
            .collect()
    };
    let trucks = |legs: &[&Leg], inflate: f64| -> Vec<[[f64; 2]; 4]> {
        legs.iter()
            .flat_map(|l| boxes(l, (tl, tw), inflate))
            .collect()
    };
    let (sx, sy, sh) = bay.spot();
    let at_spot = footprint(sx, sy, sh, tl, tw);
    let [approach, reverse, exit] = &bay.legs;
    let exits = trucks(&[exit], 0.5);
    // Per path, the loader's box at each point with a quarter metre all
    // round: what it keeps from the trucks it must never touch.
    let padded = [boxes(&paths[0], loader, 0.5), boxes(&paths[1], loader, 0.5)];
    for (path, near) in paths.iter().zip(&padded) {
        for (p, b) in path
            .path
            .points
            .iter()
            .zip(boxes(path, loader, 0.0))
            .step_by(2)
        {
            site.on_pad(path.id, p.s, &b)?;
        }
        // The truck at the spot is never touched.
        if near.iter().any(|b| boxes_overlap(b, &at_spot)) {
            return Err(format!("{} meets the truck at the spot", path.id));
        }
    }
    // The full truck drives out once the loader has backed off the exit's
    // way (its rear swings out as it turns away): from there to the face
    // the loader keeps clear of it.
    let meets_exit = |b: &[[f64; 2]; 4]| exits.iter().any(|t| boxes_overlap(b, t));
    let to_truck = &paths[1];
    let release_s = match padded[1].iter().position(meets_exit) {
        Some(0) => return Err(format!("{} meets {} at the vertex", to_truck.id, exit.id)),
        Some(i) => to_truck.path.points[i - 1].s,
        None => to_truck.path.length(),
    };
    if padded[0].iter().any(meets_exit) {
        return Err(format!("{} meets {}", paths[0].id, exit.id));
    }
    // The next truck may already be at the spot while the last one is
    // still on the exit past `clear_s` (held there by the lane or the
    // ego): the next pass to it keeps clear of that one.
    let past_clear: Vec<[[f64; 2]; 4]> = exit
        .path
        .points
        .iter()
        .zip(&exits)
        .filter(|(p, _)| p.s >= bay.clear_s)
        .map(|(_, b)| *b)
        .collect();
    for (path, near) in paths.iter().zip(&padded) {
        let meets = near
            .iter()
            .any(|b| past_clear.iter().any(|t| boxes_overlap(b, t)));
        if meets {
            return Err(format!(
                "{} meets {} past its clear point",
                path.id, exit.id
            ));
        }
    }
    // Where the loader and the next truck's way in take turns.
    let way_in = trucks(&[approach, reverse], SHARE_CLEARANCE_M);
    let to_face = &paths[0];
    let shared: Vec<bool> = boxes(to_face, loader, SHARE_CLEARANCE_M)
        .iter()
        .map(|b| way_in.iter().any(|t| boxes_overlap(b, t)))
        .collect();
    if shared.last() == Some(&true) {
        return Err("the loader's dig point meets the trucks' way into the spot".into());
    }
    let clear_s = shared
        .iter()
        .rposition(|&s| s)
        .map_or(0.0, |i| to_face.path.points[i].s + 1.0);
    let mut bay = bay;
    // The loader, not a clock, says when the truck is full.
    bay.service_s = f64::INFINITY;
    Ok((
        bay,
        LoaderWork {
            paths,
            clear_s,
            release_s,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bay::{BayKind, angle_diff};
    use crate::scenario::{Scenario, TrafficSide};
    use crate::traffic::MachineKind;
    use crate::world::generate;

    /// On both traffic sides and over seeds: the two paths leave the same
    /// vertex facing the same way; one ends facing the face, its bucket at
    /// the toe; the other square to the truck at the spot, `TIP_GAP_M` from
    /// its side, over its body; the turn is no tighter than the loader's;
    /// every box is on the pad, clear of the truck at the spot and of the
    /// ego at its start.
    #[test]
    fn the_wheel_loaders_v_lies_on_the_pad_between_the_face_and_the_truck_over_many_seeds() {
        let l = MachineKind::WheelLoader.spec();
        let t = MachineKind::HaulTruck.spec();
        for side in [TrafficSide::Right, TrafficSide::Left] {
            let mut scn = Scenario::load("haul-cycle-wheel-loader").expect("builtin");
            scn.road.traffic_side = side;
            for seed in 0..6 {
                let ctx = format!("{side:?} seed {seed}");
                let w = generate(&scn, seed).expect("fits");
                let work = w.loader.as_ref().expect("the loader's paths");
                let bay = &w.bays[0];
                assert_eq!(bay.kind, BayKind::Loading);
                assert!(bay.service_s.is_infinite(), "{ctx}: the loader says when");
                let [face, truck] = &work.paths;
                let (f0, t0) = (face.path.points[0], truck.path.points[0]);
                assert!((f0.x - t0.x).hypot(f0.y - t0.y) < 1e-6, "{ctx}: one vertex");
                assert!(angle_diff(f0.heading, t0.heading).abs() < 1e-6, "{ctx}");
                // Into the face: its front at the toe (road s 0), facing it.
                let d = *face.path.points.last().expect("points");
                let along = w.road.at(0.0).heading;
                let front = w.road.project(
                    d.x + l.length_m / 2.0 * d.heading.cos(),
                    d.y + l.length_m / 2.0 * d.heading.sin(),
                    None,
                );
                assert!(
                    (front.s - DIG_GAP_M).abs() < 1.0,
                    "{ctx}: front at {:.2} m",
                    front.s
                );
                assert!(
                    angle_diff(d.heading, along + std::f64::consts::PI).abs() < 0.1,
                    "{ctx}"
                );
                // At the truck: square to it, its front TIP_GAP_M from the
                // truck's side, within the body's length.
                let p = *truck.path.points.last().expect("points");
                let (sx, sy, sh) = bay.spot();
                assert!(
                    (angle_diff(p.heading, sh).abs() - std::f64::consts::FRAC_PI_2).abs() < 0.05,
                    "{ctx}: {:.1} degrees to the truck",
                    angle_diff(p.heading, sh).to_degrees()
                );
                let (dx, dy) = (p.x - sx, p.y - sy);
                let across = (-dx * sh.sin() + dy * sh.cos()).abs();
                let gap = across - l.length_m / 2.0 - t.width_m / 2.0;
                assert!((gap - TIP_GAP_M).abs() < 0.2, "{ctx}: gap {gap:.2} m");
                let on = dx * sh.cos() + dy * sh.sin();
                assert!(
                    on < 0.0 && on > -t.length_m / 2.0,
                    "{ctx}: over the body ({on:.1} m)"
                );
                let r = tightest_radius(&truck.path);
                assert!(r > LOADER_RADIUS_M - 0.5, "{ctx}: turns on {r:.1} m");
                assert!(
                    work.clear_s > 0.0 && work.clear_s < face.path.length(),
                    "{ctx}: {}",
                    work.clear_s
                );
                assert!(
                    work.release_s > 0.0 && work.release_s <= truck.path.length(),
                    "{ctx}"
                );
                // Clear of the truck at the spot and the ego at its start.
                let at_spot = footprint(sx, sy, sh, t.length_m, t.width_m);
                let start = w.route().at(4.0);
                let ego = footprint(
                    start.x,
                    start.y,
                    start.heading,
                    t.length_m + 2.0,
                    t.width_m + 2.0,
                );
                for q in face.path.points.iter().chain(&truck.path.points) {
                    let b = footprint(q.x, q.y, q.heading, l.length_m, l.width_m);
                    assert!(!boxes_overlap(&b, &at_spot), "{ctx}: meets the truck");
                    assert!(!boxes_overlap(&b, &ego), "{ctx}: meets the ego's start");
                }
            }
        }
    }

    /// A pad too narrow for the loader's V is refused, naming the field,
    /// rather than loading with no one.
    #[test]
    fn a_pad_too_narrow_for_the_wheel_loader_is_refused_naming_the_field() {
        let mut scn = Scenario::load("haul-cycle-wheel-loader").expect("builtin");
        scn.loading_area.as_mut().expect("pad").half_width_m = 30.0;
        let e = generate(&scn, 1).expect_err("too narrow").to_string();
        assert!(
            e.contains("loading_area.loader") && e.contains("half_width_m"),
            "{e}"
        );
    }
}
