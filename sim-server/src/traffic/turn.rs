//! Turns at junctions, for the traffic: where a machine leaves its lane
//! for a turn (every machine of a T-junction's `stem-in`, which ends at the
//! box, and a share of those on lanes that go through it), where it joins
//! the lane the turn leads to, and what machines on lanes that lie on top
//! of each other (a turn's first and last stretch are the lanes it leaves
//! and joins) see of each other as leaders.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{Activity, Agent};
use crate::junction::CONFLICT_M;
use crate::world::{ROUTE_SPACING_M, World};

/// The turns of a world, as the traffic uses them.
pub(super) struct Turns {
    /// Per lane, per lane point: the other lanes a machine there stands in,
    /// with its distance along each.
    overlaps: Vec<Vec<Vec<(usize, f64)>>>,
    /// Per lane, the turns that leave it.
    leaving: Vec<Vec<usize>>,
    /// Per lane, the turns that join it.
    joining: Vec<Vec<usize>>,
    /// Per lane, whether every machine on it turns (it ends at the box).
    must_turn: Vec<bool>,
    /// Per lane, the lane on which a machine that drove off its end comes
    /// back: the arm's machines leave by `stem-out` and come back by
    /// `stem-in`; everyone else by the lane they left.
    pub(super) reenter: Vec<usize>,
    /// Per lane, the turns that leave it grouped by junction, in the
    /// order a machine on it reaches them: where they start (the lane's
    /// distance), the junction's share of machines that turn, the turns.
    groups: Vec<Vec<(f64, f64, Vec<usize>)>>,
}

impl Turns {
    /// The turns of `world`; at each junction its `turn_share` of the
    /// road's machines turn.
    pub(super) fn new(world: &World) -> Turns {
        let n = world.lanes.len();
        let (mut leaving, mut joining) = (vec![Vec::new(); n], vec![Vec::new(); n]);
        for (i, l) in world.lanes.iter().enumerate() {
            if let Some(t) = l.turn {
                leaving[t.from].push(i);
                joining[t.to].push(i);
            }
        }
        let crosses = |l: usize| {
            world
                .junctions
                .iter()
                .any(|j| j.crossings.iter().any(|c| c.lane == l))
        };
        let must_turn: Vec<bool> = (0..n)
            .map(|l| !leaving[l].is_empty() && !crosses(l))
            .collect();
        let reenter = (0..n)
            .map(|l| {
                let road = world.lanes[l].road;
                if !joining[l].is_empty() && leaving[l].is_empty() && !crosses(l) {
                    (0..n)
                        .find(|&k| must_turn[k] && world.lanes[k].road == road)
                        .unwrap_or(l)
                } else {
                    l
                }
            })
            .collect();
        // A turn is one of its junction's lanes through the box.
        let junction_of = |t: usize| {
            world
                .junctions
                .iter()
                .position(|j| j.crossings.iter().any(|c| c.lane == t))
        };
        let groups = leaving
            .iter()
            .map(|turns| {
                let mut g: Vec<(f64, f64, Vec<usize>, Option<usize>)> = Vec::new();
                for &t in turns {
                    let j = junction_of(t);
                    match g.iter_mut().find(|x| x.3 == j) {
                        Some(x) => x.2.push(t),
                        None => {
                            let from_s = world.lanes[t].turn.map_or(0.0, |t| t.from_s);
                            let share = j.map_or(0.0, |j| world.junctions[j].turn_share);
                            g.push((from_s, share, vec![t], j));
                        }
                    }
                }
                g.sort_by(|a, b| a.0.total_cmp(&b.0));
                g.into_iter().map(|(a, b, c, _)| (a, b, c)).collect()
            })
            .collect();
        Turns {
            overlaps: overlaps(world),
            leaving,
            joining,
            must_turn,
            reenter,
            groups,
        }
    }

    /// Where machines may start on lane `lane` of length `len`, within
    /// `(lo, hi)`: not where the arm's machines turn off `stem-in` (they
    /// would start in a turn), nor within a turn's end of `stem-out`.
    pub(super) fn spawn_span(
        &self,
        world: &World,
        lane: usize,
        (lo, hi): (f64, f64),
    ) -> (f64, f64) {
        let hi = if self.must_turn[lane] {
            self.leaving[lane]
                .iter()
                .filter_map(|&t| world.lanes[t].turn)
                .map(|t| t.from_s - 10.0)
                .fold(hi, f64::min)
        } else {
            hi
        };
        let lo = if self.reenter[lane] != lane {
            self.joining[lane]
                .iter()
                .filter_map(|&t| world.lanes[t].turn)
                .map(|t| t.to_s + 10.0)
                .fold(lo, f64::max)
        } else {
            lo
        };
        (lo, hi)
    }

    /// The lane a machine on lane `lane_ix`, which moved from `s_prev` to
    /// `s` there, goes on in, and its distance along it: at a turn's end
    /// (its front there), the lane the turn joins; where turns leave its
    /// lane, one of them, drawn from `rng` (always on a lane that ends at
    /// the box; with the road's share on a road lane, once, as it passes
    /// the point, unless it is being `passed`). `None` where it stays.
    pub(super) fn next(
        &self,
        world: &World,
        lane_ix: usize,
        (s_prev, s): (f64, f64),
        length_m: f64,
        passed: bool,
        rng: &mut ChaCha8Rng,
    ) -> Option<(usize, f64)> {
        let lane = &world.lanes[lane_ix];
        if let Some(t) = lane.turn {
            let len = lane.path.length();
            return (s + length_m / 2.0 >= len).then_some((t.to, t.to_s - (len - s)));
        }
        for (from_s, share, leaving) in &self.groups[lane_ix] {
            if s < *from_s {
                break;
            }
            let turns = self.must_turn[lane_ix]
                || (s_prev < *from_s && !passed && rng.random::<f64>() < *share);
            if turns {
                return Some((leaving[rng.random_range(0..leaving.len())], s - from_s));
            }
        }
        None
    }

    /// Leader candidates for each lane from machines on other lanes: (rear
    /// s on the lane, speed). A machine counts on every lane it stands in,
    /// and on a turn, machines of the lane it joins that are past its end.
    pub(super) fn blockers(&self, world: &World, agents: &[Agent]) -> Vec<Vec<(f64, f64)>> {
        let mut out = vec![Vec::new(); world.lanes.len()];
        if self.leaving.iter().all(Vec::is_empty) {
            return out;
        }
        for a in agents {
            let Some(l) = a.lane else { continue };
            if a.activity == Activity::Waiting {
                continue;
            }
            let half = a.spec().length_m / 2.0;
            let points = &self.overlaps[l];
            let i = ((a.s.max(0.0) / ROUTE_SPACING_M).round() as usize).min(points.len() - 1);
            for &(b, b_s) in &points[i] {
                out[b].push((b_s - half, a.v));
            }
            for &t in &self.joining[l] {
                let lane = &world.lanes[t];
                if let Some(turn) = lane.turn
                    && a.s >= turn.to_s
                {
                    out[t].push((lane.path.length() + a.s - turn.to_s - half, a.v));
                }
            }
        }
        out
    }
}

/// Per lane, per lane point, the other lanes within [`CONFLICT_M`] of it
/// running the same way, with the point's distance along each: for every
/// pair of lanes of which one is a turn.
fn overlaps(world: &World) -> Vec<Vec<Vec<(usize, f64)>>> {
    let lanes = &world.lanes;
    let bbox = |r: &crate::world::Route| {
        r.points
            .iter()
            .fold([f64::MAX, f64::MAX, f64::MIN, f64::MIN], |b, p| {
                [b[0].min(p.x), b[1].min(p.y), b[2].max(p.x), b[3].max(p.y)]
            })
    };
    let boxes: Vec<[f64; 4]> = lanes.iter().map(|l| bbox(&l.path)).collect();
    lanes
        .iter()
        .enumerate()
        .map(|(a, la)| {
            let mut table = vec![Vec::new(); la.path.points.len()];
            for (b, lb) in lanes.iter().enumerate() {
                if a == b || (la.turn.is_none() && lb.turn.is_none()) {
                    continue;
                }
                let bb = boxes[b];
                for (i, p) in la.path.points.iter().enumerate() {
                    let near = p.x > bb[0] - CONFLICT_M
                        && p.x < bb[2] + CONFLICT_M
                        && p.y > bb[1] - CONFLICT_M
                        && p.y < bb[3] + CONFLICT_M;
                    if !near {
                        continue;
                    }
                    let pr = lb.path.project(p.x, p.y, None);
                    let q = lb.path.points[pr.index];
                    if pr.lateral.abs() < CONFLICT_M && (p.heading - q.heading).cos() > 0.5 {
                        table[i].push((b, pr.s));
                    }
                }
            }
            table
        })
        .collect()
}
