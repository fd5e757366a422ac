//! Lens distortion: the Brown-Conrady model, OpenCV's and ROS's
//! `plumb_bob`, with `D = [k1, k2, p1, p2, k3]`. A point at normalised
//! pinhole coordinates (x, y) = (X / Z, Y / Z), r^2 = x^2 + y^2, is seen at
//!
//! ```text
//! x' = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
//! y' = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y
//! ```
//!
//! and at pixel (f x' + cx, f y' + cy). A distorted image is rendered the
//! way CARLA and most simulators do it: as a pinhole image with the same
//! focal length over the larger (barrel) or smaller (pincushion) field the
//! lens takes in, which each output pixel then samples where its ray falls
//! (bilinear for the colour, nearest for the depth). Where each pixel
//! samples is worked out once per camera.

/// Iterations of the undistortion (Newton's method on the 2-D map).
const UNDISTORT_ITERATIONS: usize = 30;
/// Largest error of an undistorted point, mapped back (normalised
/// coordinates): a thousandth of a pixel at f = 1000.
const UNDISTORT_TOLERANCE: f64 = 1e-6;
/// Largest size of the pinhole image a distorted one is sampled from, in
/// pixels a side and as a multiple of the output's pixels.
const MAX_CANVAS_SIDE: usize = 8192;
const MAX_CANVAS_AREA: f64 = 4.0;

/// Distorts normalised pinhole coordinates.
pub fn distort(d: &[f64; 5], x: f64, y: f64) -> [f64; 2] {
    let [k1, k2, p1, p2, k3] = *d;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    [
        x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    ]
}

/// The normalised pinhole coordinates that [`distort`] takes to
/// `(xd, yd)`, by Newton's method from `(xd, yd)`; `None` where it does
/// not converge (the lens folds the image there).
pub fn undistort(d: &[f64; 5], xd: f64, yd: f64) -> Option<[f64; 2]> {
    let [k1, k2, p1, p2, k3] = *d;
    let (mut x, mut y) = (xd, yd);
    for _ in 0..UNDISTORT_ITERATIONS {
        let [fx, fy] = distort(d, x, y);
        let (ex, ey) = (fx - xd, fy - yd);
        if ex.hypot(ey) < UNDISTORT_TOLERANCE * 0.01 {
            break;
        }
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        // d(radial)/d(r2).
        let dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        let j00 = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x;
        let j01 = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y;
        let j10 = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y;
        let j11 = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x;
        let det = j00 * j11 - j01 * j10;
        if det.abs() < 1e-12 || !det.is_finite() {
            return None;
        }
        x -= (j11 * ex - j01 * ey) / det;
        y -= (j00 * ey - j10 * ex) / det;
    }
    let [fx, fy] = distort(d, x, y);
    ((fx - xd).hypot(fy - yd) < UNDISTORT_TOLERANCE && x.is_finite() && y.is_finite())
        .then_some([x, y])
}

/// Where each pixel of a distorted image samples the pinhole image it is
/// made from.
#[derive(Clone, Debug)]
pub(super) struct Remap {
    /// The pinhole image's size (pixels).
    pub width: usize,
    pub height: usize,
    /// The pinhole image's principal point (pixels).
    pub c: [f32; 2],
    /// Per output pixel, column-major like the renderer's buffers: where
    /// it samples the pinhole image (pixel coordinates).
    at: Vec<[f32; 2]>,
    /// The output's size.
    out: [usize; 2],
}

impl Remap {
    /// The remap of a `width` x `height` image with focal length `f`,
    /// principal point `c` and distortion `d`, or what is wrong with it.
    pub(super) fn new(
        d: &[f64; 5],
        width: usize,
        height: usize,
        f: f64,
        c: [f64; 2],
    ) -> Result<Remap, String> {
        if let Some(k) = d.iter().position(|v| !v.is_finite()) {
            return Err(format!("coefficient {k} is not a finite number"));
        }
        // The image's farthest corner from the principal point (normalised).
        let corner = [0.0, width as f64 - 1.0]
            .iter()
            .flat_map(|&u| {
                [0.0, height as f64 - 1.0].map(|v| ((u - c[0]) / f).hypot((v - c[1]) / f))
            })
            .fold(0.0, f64::max);
        let mut at = Vec::with_capacity(width * height);
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        for i in 0..width {
            for r in 0..height {
                let (xd, yd) = ((i as f64 - c[0]) / f, (r as f64 - c[1]) / f);
                let Some([x, y]) = undistort(d, xd, yd) else {
                    return Err(format!(
                        "it folds the image over: pixel ({i}, {r}) is where no ray \
                         through the lens lands (or several do); check the \
                         coefficients' signs and size"
                    ));
                };
                // Pixel coordinates in the pinhole image.
                let p = [x * f + c[0], y * f + c[1]];
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
                at.push(p);
            }
        }
        // Monotone along the radius out past the corner (the fold test
        // above catches most, this the rest).
        let radial = |r: f64| {
            let r2 = r * r;
            r * (1.0 + r2 * (d[0] + r2 * (d[1] + r2 * d[4])))
        };
        let ideal_corner = [0, 1].map(|k| (lo[k] - c[k]).abs().max((hi[k] - c[k]).abs()) / f);
        let ideal_corner = ideal_corner[0].hypot(ideal_corner[1]);
        let reach = ideal_corner.max(corner) * 1.05;
        let steps = 400;
        if (1..=steps).any(|k| {
            radial(reach * k as f64 / steps as f64) <= radial(reach * (k - 1) as f64 / steps as f64)
        }) {
            return Err(format!(
                "its radial part (k1, k2, k3) turns back within the image (out to r = {reach:.3} \
                 in normalised coordinates), so the lens would fold the picture over"
            ));
        }
        // The pinhole canvas, a pixel of margin round it for the bilinear
        // sample, and whole pixels from the output's so that a lens
        // without distortion samples each pixel exactly.
        let x0 = lo[0].floor() - 1.0;
        let y0 = lo[1].floor() - 1.0;
        let cw = (hi[0] - x0).floor() as usize + 2;
        let ch = (hi[1] - y0).floor() as usize + 2;
        if cw > MAX_CANVAS_SIDE
            || ch > MAX_CANVAS_SIDE
            || (cw * ch) as f64 > MAX_CANVAS_AREA * (width * height) as f64
        {
            return Err(format!(
                "it takes in too wide a field: the pinhole image it would be sampled from is \
                 {cw} x {ch} pixels (at most {MAX_CANVAS_SIDE} a side and {MAX_CANVAS_AREA} \
                 times the image's pixels); lower the barrel distortion or the field of view"
            ));
        }
        Ok(Remap {
            width: cw,
            height: ch,
            c: [(c[0] - x0) as f32, (c[1] - y0) as f32],
            at: at
                .into_iter()
                .map(|[x, y]| [(x - x0) as f32, (y - y0) as f32])
                .collect(),
            out: [width, height],
        })
    }

    /// The distorted image (colour and depth, column-major) sampled from
    /// the pinhole one (column-major, `width` x `height`), the depth into
    /// `out_depth` (cleared first).
    pub(super) fn apply(
        &self,
        rgb: &[[f32; 3]],
        depth: &[f32],
        mut out_depth: Vec<f32>,
    ) -> (Vec<[f32; 3]>, Vec<f32>) {
        let h = self.height;
        let n = self.out[0] * self.out[1];
        let mut out_rgb = Vec::with_capacity(n);
        out_depth.clear();
        out_depth.reserve(n);
        for &[x, y] in &self.at {
            // Inside the canvas by its margin: truncation is floor.
            let (ix, iy) = (x as usize, y as usize);
            let (tx, ty) = (x - ix as f32, y - iy as f32);
            let k = ix * h + iy;
            let (a, b, c, e) = (rgb[k], rgb[k + 1], rgb[k + h], rgb[k + h + 1]);
            out_rgb.push(std::array::from_fn(|ch| {
                (a[ch] * (1.0 - ty) + b[ch] * ty) * (1.0 - tx)
                    + (c[ch] * (1.0 - ty) + e[ch] * ty) * tx
            }));
            let nearest = k + usize::from(ty >= 0.5) + h * usize::from(tx >= 0.5);
            out_depth.push(depth[nearest]);
        }
        (out_rgb, out_depth)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// OpenCV's plumb_bob, worked by hand at one point.
    #[test]
    fn distort_is_opencvs_plumb_bob() {
        let d = [-0.2, 0.05, 0.001, -0.002, 0.01];
        let [x, y] = distort(&d, 0.3, -0.4);
        // r^2 = 0.25; radial = 1 - 0.05 + 0.003125 + 0.00015625.
        let radial = 0.95328125;
        let ex = 0.3 * radial + 2.0 * 0.001 * 0.3 * -0.4 + -0.002 * (0.25 + 2.0 * 0.09);
        let ey = -0.4 * radial + 0.001 * (0.25 + 2.0 * 0.16) + 2.0 * -0.002 * 0.3 * -0.4;
        assert!((x - ex).abs() < 1e-12 && (y - ey).abs() < 1e-12, "{x} {y}");
        assert_eq!(distort(&[0.0; 5], 0.3, -0.4), [0.3, -0.4]);
    }

    #[test]
    fn undistort_inverts_distort_over_the_image() {
        for d in [
            [-0.25, 0.06, 0.0, 0.0, 0.0],
            [0.15, 0.02, 0.0005, -0.0008, 0.0],
            [-0.3, 0.1, 0.001, 0.001, -0.02],
        ] {
            for k in 0..=20 {
                for j in 0..=20 {
                    let (x, y) = (k as f64 / 20.0 - 0.5, (j as f64 / 20.0 - 0.5) * 0.6);
                    let [xd, yd] = distort(&d, x, y);
                    let [ux, uy] = undistort(&d, xd, yd).expect("converges");
                    assert!(
                        (ux - x).abs() < 1e-6 && (uy - y).abs() < 1e-6,
                        "{d:?} {x} {y}"
                    );
                }
            }
        }
    }

    /// Barrel distortion takes in more than the pinhole field; pincushion
    /// less; none takes in exactly it.
    #[test]
    fn the_canvas_covers_what_the_lens_takes_in() {
        let (w, h, f) = (640usize, 360usize, 320.0);
        let c = [319.5, 179.5];
        let none = Remap::new(&[0.0; 5], w, h, f, c).expect("pinhole");
        assert_eq!((none.width, none.height), (w + 2, h + 2));
        let barrel = Remap::new(&[-0.2, 0.03, 0.0, 0.0, 0.0], w, h, f, c).expect("barrel");
        assert!(
            barrel.width > w + 40 && barrel.height > h + 10,
            "{} {}",
            barrel.width,
            barrel.height
        );
        let pin = Remap::new(&[0.2, 0.0, 0.0, 0.0, 0.0], w, h, f, c).expect("pincushion");
        assert!(
            pin.width < w && pin.height < h,
            "{} {}",
            pin.width,
            pin.height
        );
        // The centre pixel samples the centre; a corner the undistorted
        // corner.
        let at = |m: &Remap, i: usize, r: usize| m.at[i * h + r];
        let centre = at(&barrel, 320, 180);
        assert!((centre[0] - (0.5 + barrel.c[0])).abs() < 1e-3, "{centre:?}");
        let [ux, uy] =
            undistort(&[-0.2, 0.03, 0.0, 0.0, 0.0], -c[0] / f, -c[1] / f).expect("converges");
        let corner = at(&barrel, 0, 0);
        assert!((corner[0] as f64 - (ux * f + barrel.c[0] as f64)).abs() < 1e-3);
        assert!((corner[1] as f64 - (uy * f + barrel.c[1] as f64)).abs() < 1e-3);
        // Without distortion every pixel samples one pinhole pixel whole.
        for (k, p) in none.at.iter().enumerate() {
            let (i, r) = (k / h, k % h);
            assert_eq!(*p, [i as f32 + 1.0, r as f32 + 1.0]);
        }
    }

    #[test]
    fn lenses_that_fold_the_image_or_are_too_wide_are_refused() {
        let (w, h, f, c) = (640usize, 360usize, 320.0, [319.5, 179.5]);
        let fold = Remap::new(&[-0.9, 0.0, 0.0, 0.0, 0.0], w, h, f, c).expect_err("folds");
        assert!(fold.contains("fold"), "{fold}");
        let nan =
            Remap::new(&[f64::NAN, 0.0, 0.0, 0.0, 0.0], w, h, f, c).expect_err("not a number");
        assert!(nan.contains("coefficient 0"), "{nan}");
        let wide = Remap::new(&[-0.2, 0.0, 0.0, 0.0, 0.0], w, h, 120.0, c).expect_err("too wide");
        assert!(wide.contains("fold") || wide.contains("too wide"), "{wide}");
    }
}
