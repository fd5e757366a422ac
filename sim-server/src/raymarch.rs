//! A dedicated ray caster for the terrain heightfield: a max-height pyramid
//! (each level keeps the highest point of 2 x 2 cells of the level below) lets
//! a ray skip every block of terrain it passes above, and the exact test runs
//! only in the few cells near the hit. The surface is the same triangle mesh
//! rapier's `HeightField` collides with (each cell split along its
//! lower-left to upper-right diagonal in world x/y), so hits agree with the
//! physics; `mineloop-perf` measures it against parry's generic ray cast.

use crate::world::Terrain;

/// A ray hit on the terrain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TerrainHit {
    /// Distance along the (unit) ray direction.
    pub t: f32,
    /// Unit surface normal of the triangle hit.
    pub normal: [f32; 3],
    /// Index (`iy * n + ix`) of the grid node nearest the hit, for the
    /// terrain's per-node maps (its surface).
    pub node: usize,
}

/// The terrain with its max-height pyramid.
pub struct TerrainRaycaster {
    n: usize,
    res: f32,
    /// 1 / `res`.
    inv_res: f32,
    x0: f32,
    y0: f32,
    heights: Vec<f32>,
    /// `levels[l]` is `(cells per side, max heights)`; level 0 is per cell.
    levels: Vec<(usize, Vec<f32>)>,
    /// The same pyramid of the steepest triangle's slope (rise over run)
    /// in each block, for [`Self::cast_fan`].
    slopes: Vec<(usize, Vec<f32>)>,
}

impl TerrainRaycaster {
    /// Builds the pyramid of `terrain`.
    pub fn new(terrain: &Terrain) -> TerrainRaycaster {
        let n = terrain.n;
        let h = &terrain.heights;
        let cells = n - 1;
        let mut base = vec![0f32; cells * cells];
        for cy in 0..cells {
            for cx in 0..cells {
                let i = cy * n + cx;
                base[cy * cells + cx] = h[i].max(h[i + 1]).max(h[i + n]).max(h[i + n + 1]);
            }
        }
        // Each cell's two triangles (split along the lower-left to
        // upper-right diagonal) are planes with gradients from their edges.
        let mut slope = vec![0f32; cells * cells];
        for cy in 0..cells {
            for cx in 0..cells {
                let i = cy * n + cx;
                let (h00, h10, h01, h11) = (h[i], h[i + 1], h[i + n], h[i + n + 1]);
                let lower = (h10 - h00).hypot(h11 - h10);
                let upper = (h11 - h01).hypot(h01 - h00);
                slope[cy * cells + cx] = lower.max(upper) / terrain.res as f32;
            }
        }
        let levels = max_pyramid(cells, base);
        let slopes = max_pyramid(cells, slope);
        TerrainRaycaster {
            n,
            res: terrain.res as f32,
            inv_res: 1.0 / terrain.res as f32,
            x0: terrain.x0 as f32,
            y0: terrain.y0 as f32,
            heights: h.clone(),
            levels,
            slopes,
        }
    }

    /// The highest terrain node of the cells `[cx0, cx1] x [cy0, cy1]`
    /// (inclusive; every cell on the grid), or higher: the largest of the
    /// at most 2 x 2 blocks of the pyramid level whose blocks are at least
    /// as wide as the box.
    #[inline]
    pub(crate) fn max_height_in(&self, [cx0, cy0, cx1, cy1]: [usize; 4]) -> f32 {
        let span = (cx1 - cx0).max(cy1 - cy0);
        let level = ((usize::BITS - span.leading_zeros()) as usize).min(self.levels.len() - 1);
        let (side, maxes) = &self.levels[level];
        let (bx0, by0) = (cx0 >> level, cy0 >> level);
        let (bx1, by1) = ((cx1 >> level).min(side - 1), (cy1 >> level).min(side - 1));
        let row0 = by0 * side;
        let row1 = by1 * side;
        maxes[row0 + bx0]
            .max(maxes[row0 + bx1])
            .max(maxes[row1 + bx0])
            .max(maxes[row1 + bx1])
    }

    /// The steepest slope in the cells `[cx0, cx1) x [cy0, cy1)`, or more:
    /// the blocks of the pyramid level where the box is at most 4 blocks
    /// wide (it may touch 5 x 5 of them).
    fn max_slope(&self, [cx0, cy0, cx1, cy1]: [usize; 4]) -> f32 {
        let span = (cx1 - cx0).max(cy1 - cy0).max(1);
        let level = (usize::BITS - (span.div_ceil(4) - 1).leading_zeros()) as usize;
        let level = level.min(self.slopes.len() - 1);
        let (side, maxes) = &self.slopes[level];
        let (bx0, by0) = (cx0 >> level, cy0 >> level);
        let (bx1, by1) = (
            ((cx1 - 1) >> level).min(side - 1),
            ((cy1 - 1) >> level).min(side - 1),
        );
        let mut m = 0f32;
        for by in by0..=by1 {
            for bx in bx0..=bx1 {
                m = m.max(maxes[by * side + bx]);
            }
        }
        m
    }

    /// First hits of a fan of rays from `origin` (unit `dirs` in one plane
    /// through `origin`, ordered by their angle in that plane, as the beams
    /// of one LiDAR column are), into `out`: the same hits as casting each
    /// ray alone, found faster.
    ///
    /// In the fan's plane, take `s` along its horizontal direction and `w`
    /// across it. Where the plane leans from the vertical by less than the
    /// steepest terrain slope under the fan allows
    /// (`slope * tan(lean) < 1`), the
    /// ground below the surface at each `s` is an interval `w < g(s)`: so
    /// a ray above another reaches the ground at an `s` no nearer than the
    /// lower one does, and cannot hit before the `s` up to which the lower
    /// one found nothing. Each ray's cast starts there. Outside the
    /// terrain's grid there is no ground, so where a leaning fan crosses
    /// the grid's edge the ground at an `s` may not be such an interval:
    /// the bound is used only up to the `s` where the fan may first leave
    /// the grid, and each ray is cast on from there. Where the plane leans
    /// more, a ray points backwards, or the sensor is off the grid, every
    /// ray is cast alone from its origin.
    pub fn cast_fan(
        &self,
        origin: [f32; 3],
        dirs: &[[f32; 3]],
        max_t: f32,
        out: &mut Vec<Option<TerrainHit>>,
    ) {
        out.clear();
        let Some(frame) = self.fan_frame(origin, dirs, max_t) else {
            out.extend(dirs.iter().map(|&d| self.cast(origin, d, max_t)));
            return;
        };
        let (along, ascending, edge) = frame;
        // `s` up to which every ray above the last one cast is known to
        // find no ground (no further than `edge`).
        let mut clear = 0f32;
        // Whether the last ray cast found nothing at all.
        let mut missed = false;
        out.resize(dirs.len(), None);
        let last = dirs.len() - 1;
        for i in 0..dirs.len() {
            let k = if ascending { i } else { last - i };
            let d = dirs[k];
            let c = d[0] * along[0] + d[1] * along[1];
            // A little before the bound, against rounding.
            let start = (clear.min(edge) / c - FAN_START_SLACK_M).max(0.0);
            let hit = if start >= max_t {
                None
            } else if missed {
                // Above a ray that found nothing (so bounded only by the
                // grid's edge), a hit soon after the start is unlikely:
                // the pyramid first, without the walk.
                self.cast_span(origin, d, start, max_t)
            } else {
                self.cast_near(origin, d, start, max_t)
            };
            missed = hit.is_none();
            clear = clear.max(hit.map_or(max_t, |h| h.t) * c);
            out[k] = hit;
        }
    }

    /// The fan's horizontal direction in its plane, whether `dirs` go
    /// upwards in that plane, and the `s` up to which the fan stays on the
    /// grid, where [`Self::cast_fan`]'s bound holds; `None` where it does
    /// not.
    fn fan_frame(
        &self,
        o: [f32; 3],
        dirs: &[[f32; 3]],
        max_t: f32,
    ) -> Option<([f32; 2], bool, f32)> {
        let (first, last) = (*dirs.first()?, *dirs.last()?);
        let cross = |a: [f32; 3], b: [f32; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let n = cross(first, last);
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if len < 1e-4 {
            return None;
        }
        let n = n.map(|v| v / len);
        // The plane's lean from the vertical: sin = |n_z|.
        let sin = n[2].abs();
        let cos = (1.0 - sin * sin).max(0.0).sqrt();
        // Horizontal in the plane (z x n), pointing the way the rays go.
        let h = [-n[1], n[0]];
        let hl = h[0].hypot(h[1]);
        let mut along = [h[0] / hl, h[1] / hl];
        if first[0] * along[0] + first[1] * along[1] < 0.0 {
            along = [-along[0], -along[1]];
        }
        // The least horizontal component along the fan of any ray.
        let c_min = dirs
            .iter()
            .map(|d| d[0] * along[0] + d[1] * along[1])
            .fold(f32::MAX, f32::min);
        if c_min < FAN_MIN_ALONG {
            return None;
        }
        // Upwards in the plane: its unit vector across `along` with z > 0
        // is (n x along3) or its opposite; the rays' order follows the
        // sign of `w` from the first to the last.
        let up = cross(n, [along[0], along[1], 0.0]);
        let up = if up[2] < 0.0 { up.map(|v| -v) } else { up };
        let w = |d: [f32; 3]| d[0] * up[0] + d[1] * up[1] + d[2] * up[2];
        let ascending = w(first) <= w(last);
        // The caller's promise: the rays are ordered by their angle.
        let tan = |d: &[f32; 3]| w(*d) / (d[0] * along[0] + d[1] * along[1]);
        debug_assert!(
            dirs.windows(2).all(|p| {
                let step = tan(&p[1]) - tan(&p[0]);
                if ascending {
                    step >= -1e-4
                } else {
                    step <= 1e-4
                }
            }),
            "cast_fan: rays not ordered by their angle in the fan"
        );
        // The fan within `max_t` lies in the triangle of the origin and the
        // outer rays at `max_t / cos(half its angle)`; the grid is convex.
        let cos_half = ((1.0 + first[0] * last[0] + first[1] * last[1] + first[2] * last[2]) / 2.0)
            .max(0.0)
            .sqrt();
        if cos_half < 0.1 {
            return None;
        }
        let reach = max_t / cos_half;
        // The triangle in grid units, shrunk towards the origin by the
        // largest `f` (at most 1) that keeps it on the grid: scaled by `f`,
        // it holds the rays up to `f max_t`, and so the fan's slices up to
        // `s = f max_t c_min`.
        let to_grid = |x: f32, y: f32| [(x - self.x0) * self.inv_res, (y - self.y0) * self.inv_res];
        let cells = (self.n - 1) as f32;
        let og = to_grid(o[0], o[1]);
        let inside = |p: [f32; 2]| p.iter().all(|&u| u > 0.0 && u < cells);
        if !inside(og) {
            return None;
        }
        let mut f = 1f32;
        let ends = [first, last].map(|d| to_grid(o[0] + d[0] * reach, o[1] + d[1] * reach));
        for end in ends {
            for k in 0..2 {
                let step = end[k] - og[k];
                // Inside by a hundredth of a cell, against rounding.
                let room = if step > 0.0 {
                    (cells - 0.01 - og[k]) / step
                } else if step < 0.0 {
                    (0.01 - og[k]) / step
                } else {
                    1.0
                };
                f = f.min(room);
            }
        }
        if f <= 0.0 {
            return None;
        }
        let corners = [og, ends[0], ends[1]].map(|p| [0, 1].map(|k| og[k] + (p[k] - og[k]) * f));
        let lo = |k: usize| corners.iter().map(|c| c[k]).fold(f32::MAX, f32::min) as usize;
        let hi = |k: usize| corners.iter().map(|c| c[k]).fold(0.0, f32::max) as usize + 1;
        let slope = self.max_slope([lo(0), lo(1), hi(0).min(self.n - 1), hi(1).min(self.n - 1)]);
        let edge = if f >= 1.0 {
            f32::MAX
        } else {
            f * max_t * c_min
        };
        (slope * sin < FAN_SLOPE_MARGIN * cos).then_some((along, ascending, edge))
    }

    /// [`Self::cast_span`] for a ray that is likely to hit soon after
    /// `t_min`: its first [`FAN_NEAR_M`] are walked cell by cell, without
    /// descending the pyramid from the top.
    fn cast_near(
        &self,
        origin: [f32; 3],
        dir: [f32; 3],
        t_min: f32,
        max_t: f32,
    ) -> Option<TerrainHit> {
        let t_end = (t_min + FAN_NEAR_M).min(max_t);
        let ray = Ray::new(origin, dir);
        let cells = self.n - 1;
        // The walk stops at `t_end`, so the whole grid bounds it.
        let region = [0, 0, cells, cells];
        if let Some((a, b)) = self.clip(&ray, region, (t_min, t_end))
            && let Some(hit) = self.walk(&ray, 0, region, a, b)
        {
            return Some(hit);
        }
        if t_end < max_t {
            self.cast_ray_span(&ray, t_end, max_t)
        } else {
            None
        }
    }

    /// First hit of the ray `origin + t * dir` with `t` in `[t_min, max_t]`.
    fn cast_span(
        &self,
        origin: [f32; 3],
        dir: [f32; 3],
        t_min: f32,
        max_t: f32,
    ) -> Option<TerrainHit> {
        self.cast_ray_span(&Ray::new(origin, dir), t_min, max_t)
    }

    /// [`Self::cast_span`] of a ray already set up.
    fn cast_ray_span(&self, ray: &Ray, t_min: f32, max_t: f32) -> Option<TerrainHit> {
        let top = self.levels.len() - 1;
        let cells = self.n - 1;
        let (a, b) = self.clip(ray, [0, 0, cells, cells], (t_min, max_t))?;
        self.node(ray, top, 0, 0, a, b)
    }

    /// First hit of the ray `origin + t * dir` (`dir` a unit vector) with
    /// `t` in `[0, max_t]`. A ray starting below the surface hits at `t = 0`.
    pub fn cast(&self, origin: [f32; 3], dir: [f32; 3], max_t: f32) -> Option<TerrainHit> {
        self.cast_span(origin, dir, 0.0, max_t)
    }

    /// `t` interval of the ray inside the x/y box of cells
    /// `[cx0, cx1) x [cy0, cy1)` (`cells = [cx0, cy0, cx1, cy1]`), clipped
    /// to `[t0, t1]`.
    fn clip(&self, ray: &Ray, cells: [usize; 4], (t0, t1): (f32, f32)) -> Option<(f32, f32)> {
        let [cx0, cy0, cx1, cy1] = cells;
        let (mut a, mut b) = (t0, t1);
        for axis in 0..2 {
            let (lo, hi, o, d) = if axis == 0 {
                (
                    self.x0 + cx0 as f32 * self.res,
                    self.x0 + cx1 as f32 * self.res,
                    ray.o[0],
                    ray.d[0],
                )
            } else {
                (
                    self.y0 + cy0 as f32 * self.res,
                    self.y0 + cy1 as f32 * self.res,
                    ray.o[1],
                    ray.d[1],
                )
            };
            if d.abs() < 1e-12 {
                if o < lo || o > hi {
                    return None;
                }
            } else {
                let inv = ray.inv[axis];
                let (ta, tb) = if inv > 0.0 {
                    ((lo - o) * inv, (hi - o) * inv)
                } else {
                    ((hi - o) * inv, (lo - o) * inv)
                };
                a = a.max(ta);
                b = b.min(tb);
            }
        }
        (a <= b).then_some((a, b))
    }

    /// The ray in block `(cx, cy)` of `level` over `[t0, t1]`, the part of
    /// the ray inside the block (the caller has clipped it).
    fn node(
        &self,
        ray: &Ray,
        level: usize,
        cx: usize,
        cy: usize,
        t0: f32,
        t1: f32,
    ) -> Option<TerrainHit> {
        let (side, maxes) = &self.levels[level];
        let span = 1usize << level;
        let cells = self.n - 1;
        let (mut a, mut b) = (t0, t1);
        // Keep only the part of the interval where the ray is not above the
        // block's highest point: rising rays leave it, falling rays enter it.
        let top = maxes[cy * side + cx];
        let (oz, dz) = (ray.o[2], ray.d[2]);
        if dz > 0.0 {
            b = b.min((top - oz) / dz);
        } else if dz < 0.0 {
            a = a.max((top - oz) / dz);
        } else if oz > top {
            return None;
        }
        if a > b {
            return None;
        }
        if level == 0 {
            return self.cell(ray, cx, cy, a, b);
        }
        if level <= DDA_LEVEL {
            // Small blocks: walk their cells in ray order (a 2-D DDA)
            // rather than recurse; grazing rays spend their time here.
            let (cx0, cy0) = (cx * span, cy * span);
            let (cx1, cy1) = (((cx + 1) * span).min(cells), ((cy + 1) * span).min(cells));
            return self.walk(ray, 0, [cx0, cy0, cx1, cy1], a, b);
        }
        // The four children meet at the block's mid lines: the ray crosses
        // them at two times that cut [a, b] into at most three pieces, each
        // in one child, already in ray order.
        let child_side = self.levels[level - 1].0;
        let half = span / 2;
        let (kx0, ky0) = (2 * cx, 2 * cy);
        let xmid = self.x0 + ((kx0 + 1) * half) as f32 * self.res;
        let ymid = self.y0 + ((ky0 + 1) * half) as f32 * self.res;
        // When the ray is on the high side of a mid line: from the time it
        // crosses it, as the walk steps, not from its rounded position (a
        // ray along the line, a hair to one side, would round onto it).
        let crossing = |axis: usize, mid: f32| (mid - ray.o[axis]) * ray.inv[axis];
        let (cx_t, cy_t) = (crossing(0, xmid), crossing(1, ymid));
        let high = |axis: usize, mid: f32, crossing: f32, t: f32| {
            let d = ray.d[axis];
            if d.abs() < 1e-12 {
                ray.o[axis] >= mid
            } else if d > 0.0 {
                t >= crossing
            } else {
                t < crossing
            }
        };
        let cut = |t: f32| {
            if t.is_finite() && t > a && t < b {
                t
            } else {
                b
            }
        };
        let (tx, ty) = (cut(cx_t), cut(cy_t));
        let cuts = [a, tx.min(ty), tx.max(ty), b];
        for w in cuts.windows(2) {
            let (u, v) = (w[0], w[1]);
            if v < u || (v == u && u != a) {
                continue;
            }
            let tm = 0.5 * (u + v);
            let kx = kx0 + usize::from(high(0, xmid, cx_t, tm));
            let ky = ky0 + usize::from(high(1, ymid, cy_t, tm));
            if kx < child_side
                && ky < child_side
                && let Some(hit) = self.node(ray, level - 1, kx, ky, u, v)
            {
                return Some(hit);
            }
        }
        None
    }

    /// Amanatides-Woo walk over the level-`level` cells of the region
    /// `[cx0, cx1) x [cy0, cy1)` (in level-0 cells) that the ray crosses in
    /// `[a, b]`, in order. Where the ray is not entirely above a cell's
    /// highest point it walks that cell's finer cells the same way, down to
    /// the exact test at level 0 (a hierarchical DDA). The caster walks
    /// single cells (level 0): starting at 2 x 2 or 4 x 4 cells measured no
    /// faster.
    fn walk(
        &self,
        ray: &Ray,
        level: usize,
        cells: [usize; 4],
        a: f32,
        b: f32,
    ) -> Option<TerrainHit> {
        let [cx0, cy0, cx1, cy1] = cells;
        let (side, maxes) = (&self.levels[level].0, &self.levels[level].1);
        let span = 1usize << level;
        let size = self.res * span as f32;
        let inv_size = self.inv_res / span as f32;
        let cells0 = self.n - 1;
        // The region in this level's cells.
        let (lx0, ly0) = (cx0 / span, cy0 / span);
        let (lx1, ly1) = (cx1.div_ceil(span), cy1.div_ceil(span));
        let cell_of = |axis: usize, t: f32, lo: usize, hi: usize| {
            let origin = if axis == 0 { self.x0 } else { self.y0 };
            // Raised to `lo` (whole, not negative) first, truncation is
            // floor (and no call to `floorf` on the baseline x86-64 target).
            let c = (ray.o[axis] + ray.d[axis] * t - origin) * inv_size;
            (c.max(lo as f32) as u32 as usize).min(hi - 1)
        };
        let mut ix = cell_of(0, a, lx0, lx1);
        let mut iy = cell_of(1, a, ly0, ly1);
        let next = |axis: usize, c: usize| -> f32 {
            let d = ray.d[axis];
            if d.abs() < 1e-12 {
                return f32::INFINITY;
            }
            let origin = if axis == 0 { self.x0 } else { self.y0 };
            let edge = origin + (c + usize::from(d > 0.0)) as f32 * size;
            (edge - ray.o[axis]) * ray.inv[axis]
        };
        let mut tx = next(0, ix);
        let mut ty = next(1, iy);
        let (dtx, dty) = (size * ray.inv[0].abs(), size * ray.inv[1].abs());
        let mut t = a;
        let z = |t: f32| ray.o[2] + ray.d[2] * t;
        // A ray along a cell edge may start in the cell beside the one it
        // lies in (its position rounds onto the edge): the step to the
        // right cell then crosses the edge before `t`, and `t` stays.
        loop {
            let exit = tx.min(ty).min(b).max(t);
            if z(t).min(z(exit)) <= maxes[iy * side + ix] {
                let hit = if level == 0 {
                    self.cell(ray, ix, iy, t, exit)
                } else {
                    let region = [
                        ix * span,
                        iy * span,
                        ((ix + 1) * span).min(cells0),
                        ((iy + 1) * span).min(cells0),
                    ];
                    self.walk(ray, level - 1, region, t, exit)
                };
                if hit.is_some() {
                    return hit;
                }
            }
            if exit >= b {
                return None;
            }
            if tx <= ty {
                if ray.d[0] > 0.0 {
                    ix += 1;
                    if ix >= lx1 {
                        return None;
                    }
                } else {
                    if ix == lx0 {
                        return None;
                    }
                    ix -= 1;
                }
                t = t.max(tx);
                tx += dtx;
            } else {
                if ray.d[1] > 0.0 {
                    iy += 1;
                    if iy >= ly1 {
                        return None;
                    }
                } else {
                    if iy == ly0 {
                        return None;
                    }
                    iy -= 1;
                }
                t = t.max(ty);
                ty += dty;
            }
        }
    }

    /// Exact test in one cell over `[a, b]`: the height along the ray is
    /// piecewise linear with one kink where it crosses the diagonal, so the
    /// ray's height above the surface is worked out at `a`, `b` and the
    /// kink, and interpolated between them.
    // Inlined into the walk and the descent: as a call, the caller's
    // live floats were spilled around it on every cell tested.
    #[inline(always)]
    fn cell(&self, ray: &Ray, cx: usize, cy: usize, a: f32, b: f32) -> Option<TerrainHit> {
        let n = self.n;
        let i = cy * n + cx;
        let (h00, h10) = (self.heights[i], self.heights[i + 1]);
        let (h01, h11) = (self.heights[i + n], self.heights[i + n + 1]);
        let (ox, oy) = (
            self.x0 + cx as f32 * self.res,
            self.y0 + cy as f32 * self.res,
        );
        let inv = self.inv_res;
        // The ray in the cell's units (u, v in [0, 1]) and its height.
        let at = |t: f32| {
            (
                (ray.o[0] + ray.d[0] * t - ox) * inv,
                (ray.o[1] + ray.d[1] * t - oy) * inv,
                ray.o[2] + ray.d[2] * t,
            )
        };
        // Which triangle, and its height and slopes.
        let surface = |u: f32, v: f32| {
            if u >= v {
                (
                    h00 + u * (h10 - h00) + v * (h11 - h10),
                    h10 - h00,
                    h11 - h10,
                )
            } else {
                (
                    h00 + v * (h01 - h00) + u * (h11 - h01),
                    h11 - h01,
                    h01 - h00,
                )
            }
        };
        let (ua, va, za) = at(a);
        let (ub, vb, zb) = at(b);
        let fa = za - surface(ua, va).0;
        if fa <= 0.0 {
            let (u, v) = (ua.clamp(0.0, 1.0), va.clamp(0.0, 1.0));
            return Some(self.hit(
                a,
                surface(u, v),
                crate::world::nearest_corner(self.n, i, u, v),
            ));
        }
        let fb = zb - surface(ub, vb).0;
        // Split at the diagonal (u = v) when the ray crosses it inside [a, b].
        let (ga, gb) = (ua - va, ub - vb);
        let (tb, fb) = if (ga > 0.0) != (gb > 0.0) && (ga - gb).abs() > 1e-12 {
            let r = ga / (ga - gb);
            let tm = a + (b - a) * r;
            let (um, vm, zm) = at(tm);
            let fm = zm - surface(um, vm).0;
            if fm <= 0.0 {
                let t = a + (tm - a) * fa / (fa - fm);
                return Some(self.hit_at(ray, t, (i, ox, oy), &surface));
            }
            // The second piece, from the kink.
            if fb <= 0.0 {
                let t = tm + (b - tm) * fm / (fm - fb);
                return Some(self.hit_at(ray, t, (i, ox, oy), &surface));
            }
            return None;
        } else {
            (b, fb)
        };
        (fb <= 0.0).then(|| {
            let t = a + (tb - a) * fa / (fa - fb);
            self.hit_at(ray, t, (i, ox, oy), &surface)
        })
    }

    /// The hit at `t` of a ray in the cell of lower-left node `i` at
    /// `(ox, oy)` whose triangles `surface` gives.
    fn hit_at(
        &self,
        ray: &Ray,
        t: f32,
        (i, ox, oy): (usize, f32, f32),
        surface: &impl Fn(f32, f32) -> (f32, f32, f32),
    ) -> TerrainHit {
        let u = ((ray.o[0] + ray.d[0] * t - ox) * self.inv_res).clamp(0.0, 1.0);
        let v = ((ray.o[1] + ray.d[1] * t - oy) * self.inv_res).clamp(0.0, 1.0);
        self.hit(
            t,
            surface(u, v),
            crate::world::nearest_corner(self.n, i, u, v),
        )
    }

    /// The hit at `t` on the triangle of height and slopes `(_, sx, sy)`,
    /// nearest node `node`.
    fn hit(&self, t: f32, (_, sx, sy): (f32, f32, f32), node: usize) -> TerrainHit {
        let (nx, ny) = (-sx * self.inv_res, -sy * self.inv_res);
        let inv_len = 1.0 / (nx * nx + ny * ny + 1.0).sqrt();
        TerrainHit {
            t,
            normal: [nx * inv_len, ny * inv_len, inv_len],
            node,
        }
    }
}

struct Ray {
    o: [f32; 3],
    d: [f32; 3],
    /// 1 / d for x and y (infinite for a zero component).
    inv: [f32; 2],
}

impl Ray {
    fn new(o: [f32; 3], d: [f32; 3]) -> Ray {
        let inv = |d: f32| {
            if d.abs() < 1e-12 {
                f32::INFINITY
            } else {
                1.0 / d
            }
        };
        Ray {
            o,
            d,
            inv: [inv(d[0]), inv(d[1])],
        }
    }
}

/// Pyramid levels at and below which a block's cells are walked in order
/// instead of descended into (level 3: blocks of 8 x 8 cells). Measured
/// with `mineloop-perf sensors` on the four corner OS2-128s, two threads:
/// levels 2 to 7 with walks starting at levels 0 to 2 all fell within 5 %
/// of this choice, with 5.17 M rays/s the best.
const DDA_LEVEL: usize = 3;
/// `(cells per side, values)` of each level, from `base` (`cells` x
/// `cells`) up to one block; each block keeps the largest of its 2 x 2.
fn max_pyramid(cells: usize, base: Vec<f32>) -> Vec<(usize, Vec<f32>)> {
    let mut levels = vec![(cells, base)];
    while levels.last().is_some_and(|(side, _)| *side > 1) {
        let (side, prev) = levels.last().map(|(s, v)| (*s, v)).expect("non-empty");
        let next_side = side.div_ceil(2);
        let mut next = vec![f32::MIN; next_side * next_side];
        for cy in 0..side {
            for cx in 0..side {
                let m = &mut next[(cy / 2) * next_side + cx / 2];
                *m = m.max(prev[cy * side + cx]);
            }
        }
        levels.push((next_side, next));
    }
    levels
}

/// [`TerrainRaycaster::cast_fan`] bounds a ray only where the plane's lean
/// keeps `max_slope * tan(lean)` under this (1 is the exact limit).
const FAN_SLOPE_MARGIN: f32 = 0.9;
/// Smallest horizontal component, along the fan, of a ray it bounds.
const FAN_MIN_ALONG: f32 = 0.05;
/// How far past its start a fan ray is walked cell by cell before the
/// pyramid takes over (m). Measured on the four corner OS2-128s' sweeps at
/// the full suite's start, one thread, alternated: 4, 8, 16, 32 and 64 m
/// took about 50, 48, 46, 46 and 47 ms.
const FAN_NEAR_M: f32 = 16.0;
/// How far before its bound a fan ray's cast starts (m): rounding in the
/// ray below it must not hide a hit.
const FAN_START_SLACK_M: f32 = 0.01;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use crate::sim::Simulation;
    use rand::{Rng, SeedableRng};
    use rapier3d::prelude::*;

    /// The pyramid caster and parry's heightfield agree on the same rays:
    /// same hit or miss, same distance, same normal.
    #[test]
    fn agrees_with_parry_on_random_rays() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        scn.lidar.clear();
        let sim = Simulation::new(scn, 4).expect("world");
        let caster = TerrainRaycaster::new(&sim.world.terrain);
        let filter = QueryFilter::default().exclude_rigid_body(sim.truck.body);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (mut hits, mut checked) = (0, 0);
        for _ in 0..20_000 {
            let o = [
                rng.random_range(-330.0..330.0),
                rng.random_range(-330.0..330.0),
                rng.random_range(-5.0..40.0),
            ];
            let az: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            let el: f32 = rng.random_range(-1.4..0.3);
            let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
            let ours = caster.cast(o, d, 200.0);
            let ray = rapier3d::prelude::Ray::new(
                Vector::new(o[0], o[1], o[2]),
                Vector::new(d[0], d[1], d[2]),
            );
            let theirs = sim
                .physics
                .cast_ray_and_get_normal(&ray, 200.0, true, filter);
            let below = o[2] < sim.world.terrain.height_at(o[0] as f64, o[1] as f64) as f32;
            if below {
                continue; // parry reports solid-interior hits differently; covered below
            }
            checked += 1;
            match (ours, theirs) {
                (Some(a), Some((_, b))) => {
                    hits += 1;
                    // The nearest node, as the terrain rounds the hit
                    // point (but a hair from a half-cell line).
                    let p = [0, 1].map(|k| o[k] as f64 + d[k] as f64 * a.t as f64);
                    let t = &sim.world.terrain;
                    let frac = [p[0] - t.x0, p[1] - t.y0].map(|v| (v / t.res).fract());
                    if frac.iter().all(|f| (f - 0.5).abs() > 1e-3) {
                        assert_eq!(a.node, t.nearest_node(p[0], p[1]), "{o:?} {d:?}");
                    }
                    assert!(
                        (a.t - b.time_of_impact).abs() < 2e-3 * (1.0 + a.t),
                        "{o:?} {d:?}: {} vs {}",
                        a.t,
                        b.time_of_impact
                    );
                    let dot = a.normal[0] * b.normal.x
                        + a.normal[1] * b.normal.y
                        + a.normal[2] * b.normal.z;
                    assert!(
                        dot > 0.999,
                        "{o:?} {d:?}: normal {:?} vs {:?}",
                        a.normal,
                        b.normal
                    );
                }
                (None, None) => {}
                (a, b) => panic!("{o:?} {d:?}: ours {a:?}, parry {b:?}"),
            }
        }
        assert!(
            checked > 10_000 && hits > 5_000,
            "checked {checked}, hits {hits}"
        );
    }

    /// A fan (a LiDAR column's beams) finds the hits its rays find alone,
    /// on a road's terrain and in a pit's benched walls, over fans that
    /// lean from nothing to past where its bound holds.
    #[test]
    fn a_fan_finds_the_hits_its_rays_find_alone() {
        // Fans cast ray by ray, over both worlds (the pit's benches are too
        // steep for the bound under some leaning fans).
        let mut unbounded = 0;
        for (name, span) in [("haul-road-short", 330.0f32), ("open-pit", 420.0)] {
            let mut scn = Scenario::load(name).expect("builtin");
            scn.lidar.clear();
            let sim = Simulation::new(scn, 4).expect("world");
            let caster = TerrainRaycaster::new(&sim.world.terrain);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let (mut bounded, mut at_edge, mut hits, mut out) = (0, 0, 0, Vec::new());
            for _ in 0..600 {
                let (x, y) = (rng.random_range(-span..span), rng.random_range(-span..span));
                // One in five is level, on a grid node, and looks along a
                // grid axis: its rays run along cell edges.
                let level = rng.random::<f32>() < 0.2;
                let (x, y) = if level {
                    (x.round(), y.round())
                } else {
                    (x, y)
                };
                let ground = sim.world.terrain.height_at(x as f64, y as f64) as f32;
                let o = [x, y, ground + rng.random_range(1.0..8.0)];
                // A sensor yawed at random and pitched or rolled by up to
                // 30 degrees; its column at a random azimuth.
                let rot = Rotation::from_euler(
                    rapier3d::glamx::EulerRot::ZYX,
                    rng.random_range(0.0..std::f32::consts::TAU),
                    rng.random_range(-0.5..0.5f32) * rng.random::<f32>(),
                    rng.random_range(-0.5..0.5f32) * rng.random::<f32>(),
                );
                let rot = if level { Rotation::IDENTITY } else { rot };
                let az: f32 = if level {
                    std::f32::consts::FRAC_PI_2 * rng.random_range(0..4) as f32
                } else {
                    rng.random_range(0.0..std::f32::consts::TAU)
                };
                let half = 11.25f32.to_radians();
                let mut dirs: Vec<[f32; 3]> = (0..128)
                    .map(|b| {
                        let el = half - 2.0 * half * b as f32 / 127.0;
                        let d = Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
                        (rot * d).to_array()
                    })
                    .collect();
                // Top to bottom (a LiDAR's ring order) or bottom to top.
                if rng.random::<bool>() {
                    dirs.reverse();
                }
                let frame = caster.fan_frame(o, &dirs, 200.0);
                bounded += usize::from(frame.is_some());
                at_edge += usize::from(frame.is_some_and(|(_, _, edge)| edge < f32::MAX));
                caster.cast_fan(o, &dirs, 200.0, &mut out);
                for (d, fan) in dirs.iter().zip(&out) {
                    match (fan, caster.cast(o, *d, 200.0)) {
                        (Some(a), Some(b)) => {
                            hits += 1;
                            assert!(
                                (a.t - b.t).abs() < 1e-3 * (1.0 + b.t),
                                "{name} {o:?} {d:?}: {a:?} vs {b:?}"
                            );
                            assert!(
                                a.normal
                                    .iter()
                                    .zip(b.normal)
                                    .map(|(p, q)| p * q)
                                    .sum::<f32>()
                                    > 0.9999
                            );
                        }
                        (None, None) => {}
                        (a, b) => panic!("{name} {o:?} {d:?}: fan {a:?}, alone {b:?}"),
                    }
                }
            }
            println!("{name}: {bounded} of 600 fans bounded, {at_edge} up to the grid's edge");
            assert!(bounded > 300, "{name}: {bounded} of 600 fans bounded");
            assert!(at_edge > 100, "{name}: {at_edge} fans bounded to the edge");
            unbounded += 600 - bounded;
            assert!(hits > 20_000, "{name}: {hits} hits");
        }
        assert!(unbounded > 10, "{unbounded} fans cast ray by ray");
    }

    /// The height pyramid's answer for a box of cells is never below the
    /// highest node of its cells, nor above the highest node of a box
    /// grown by twice its size on every side.
    #[test]
    fn the_height_query_covers_the_box() {
        let mut scn = Scenario::load("open-pit").expect("builtin");
        scn.lidar.clear();
        let sim = Simulation::new(scn, 4).expect("world");
        let caster = TerrainRaycaster::new(&sim.world.terrain);
        let (n, cells) = (caster.n, caster.n - 1);
        let h = &caster.heights;
        // Every node of the cells [x0, x1] x [y0, y1].
        let brute = |[x0, y0, x1, y1]: [usize; 4]| {
            (y0..=y1 + 1)
                .flat_map(|y| (x0..=x1 + 1).map(move |x| h[y * n + x]))
                .fold(f32::MIN, f32::max)
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for k in 0..600 {
            let (x0, y0) = (rng.random_range(0..cells), rng.random_range(0..cells));
            // Single cells, lines of cells and boxes up to the whole grid.
            let reach = [1, 4, 40, cells][k % 4];
            let (w, hh) = (rng.random_range(0..reach), rng.random_range(0..reach));
            let b = [x0, y0, (x0 + w).min(cells - 1), (y0 + hh).min(cells - 1)];
            let q = caster.max_height_in(b);
            assert!(q >= brute(b), "{b:?}: {q} under {}", brute(b));
            // No more than the nodes of the box grown by its size.
            let span = w.max(hh).max(1);
            let wide = [
                b[0].saturating_sub(2 * span),
                b[1].saturating_sub(2 * span),
                (b[2] + 2 * span).min(cells - 1),
                (b[3] + 2 * span).min(cells - 1),
            ];
            assert!(q <= brute(wide), "{b:?}: {q} over {}", brute(wide));
        }
    }

    /// The slope pyramid's answer for a box is never below the steepest
    /// cell in it, nor above the steepest cell of a box four times as wide.
    #[test]
    fn the_slope_query_covers_the_box() {
        let mut scn = Scenario::load("open-pit").expect("builtin");
        scn.lidar.clear();
        let sim = Simulation::new(scn, 4).expect("world");
        let caster = TerrainRaycaster::new(&sim.world.terrain);
        let cells = caster.n - 1;
        let base = &caster.slopes[0].1;
        let brute = |[x0, y0, x1, y1]: [usize; 4]| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .map(|(x, y)| base[y * cells + x])
                .fold(0f32, f32::max)
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..400 {
            let (x0, y0) = (rng.random_range(0..cells), rng.random_range(0..cells));
            let (w, h) = (rng.random_range(1..300usize), rng.random_range(1..300usize));
            let b = [x0, y0, (x0 + w).min(cells), (y0 + h).min(cells)];
            let q = caster.max_slope(b);
            assert!(q >= brute(b), "{b:?}: {q} under {}", brute(b));
            let span = w.max(h);
            let wide = [
                b[0].saturating_sub(2 * span),
                b[1].saturating_sub(2 * span),
                (b[2] + 2 * span).min(cells),
                (b[3] + 2 * span).min(cells),
            ];
            assert!(q <= brute(wide), "{b:?}: {q} over {}", brute(wide));
        }
    }

    #[test]
    fn a_ray_from_below_the_surface_hits_at_zero_and_one_above_misses_upwards() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        scn.lidar.clear();
        let sim = Simulation::new(scn, 4).expect("world");
        let caster = TerrainRaycaster::new(&sim.world.terrain);
        let h = sim.world.terrain.height_at(12.3, -45.6) as f32;
        let below = caster
            .cast([12.3, -45.6, h - 1.0], [0.0, 0.0, 1.0], 10.0)
            .expect("inside");
        assert_eq!(below.t, 0.0);
        assert!(
            caster
                .cast([12.3, -45.6, h + 1.0], [0.0, 0.0, 1.0], 100.0)
                .is_none()
        );
        let down = caster
            .cast([12.3, -45.6, h + 10.0], [0.0, 0.0, -1.0], 100.0)
            .expect("ground");
        assert!((down.t - 10.0).abs() < 0.05, "{}", down.t);
    }
}
