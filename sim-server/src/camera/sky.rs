//! The sky as the cameras see it, following the sun: a blue dome paler at
//! the horizon that dims as the sun sinks, the sun's disc and its glow
//! (the aureole of light scattered forward by the air's haze), a horizon
//! warming towards a low sun, all veiled towards the airlight in fog, dust
//! and rain (where the sun's glow stays as a bright patch in the haze and
//! its disc fades out), and near black at night.

use rapier3d::prelude::*;

use crate::scenario::LightSpec;
use crate::weather::WeatherSpec;

/// The sun's angular radius (rad): 0.27 degrees.
const SUN_RADIUS_RAD: f32 = 0.0047;
/// The disc's linear radiance: far above white, so it saturates.
const SUN_DISC: f32 = 30.0;
/// Below this elevation (degrees) the horizon warms towards the sun, most
/// at the horizon itself.
const WARM_BELOW_DEG: f64 = 15.0;
/// Below this elevation (degrees) the dome dims with the sun.
const DIM_BELOW_DEG: f64 = 25.0;
/// Entries of the glow table over sin(theta / 2), theta the angle to the
/// sun.
const GLOW_STEPS: usize = 1023;

/// The sky of one frame, its terms worked out for the pixel loop.
pub(super) struct Sky {
    /// Towards the sun (world), unit.
    sun: Vector,
    night: bool,
    /// Night: the one colour of the sky.
    night_colour: [f32; 3],
    /// Day, per channel: the dome at the horizon and its fall towards the
    /// zenith (already dimmed and veiled), the glow's colour (times its
    /// strength, veiled), the low sun's warm band (likewise), and the
    /// haze's glow towards the sun.
    horizon: [f32; 3],
    zenith_fall: [f32; 3],
    glow: [f32; 3],
    warm: [f32; 3],
    haze: [f32; 3],
    /// The disc's added radiance, through the haze.
    disc: f32,
    /// `cos` of the sun's angular radius: directions above it see the disc.
    cos_disc: f32,
}

impl Sky {
    /// The sky under `weather` and `light`, with the sun at `strength` (1
    /// in a clear sky, 0 at night) and `air` the weather's airlight.
    pub(super) fn new(
        weather: &WeatherSpec,
        light: &LightSpec,
        strength: f32,
        air: [f32; 3],
        night: bool,
    ) -> Sky {
        let e = light.sun_elevation_deg;
        let strength = if night { 0.0 } else { strength };
        let dome = (0.45 + 0.55 * (e / DIM_BELOW_DEG).clamp(0.0, 1.0)) as f32;
        let veil = (1.0 - (-weather.extinction() * 300.0).exp()) as f32;
        let clear = 1.0 - veil;
        let warm = warmth(light) * strength;
        let night_sky = [0.0008, 0.001, 0.0025];
        Sky {
            sun: Vector::from_array(light.sun_direction().map(|v| v as f32)),
            night,
            night_colour: std::array::from_fn(|i| night_sky[i] * clear + air[i] * veil),
            horizon: std::array::from_fn(|i| [0.55, 0.68, 0.85][i] * dome * clear + air[i] * veil),
            zenith_fall: std::array::from_fn(|i| [0.3, 0.25, 0.1][i] * dome * clear),
            glow: std::array::from_fn(|i| [1.0, 0.92, 0.8][i] * strength * clear),
            warm: std::array::from_fn(|i| [0.45, 0.12, -0.3][i] * warm * clear),
            haze: std::array::from_fn(|i| air[i] * veil * strength),
            disc: SUN_DISC * strength * clear.powi(3),
            cos_disc: SUN_RADIUS_RAD.cos(),
        }
    }

    /// Fills `out` with the sky along the rays `ray + down * b` (world,
    /// not unit) for the `b` of each row in `rows`.
    pub(super) fn fill(&self, ray: Vector, down: Vector, rows: &[f32], out: &mut [[f32; 3]]) {
        if self.night {
            out.fill(self.night_colour);
            return;
        }
        let table = glow_table();
        // `|ray + down b|` and the ray's rise and cosine to the sun, as
        // polynomials in `b`.
        let (rr, rd, dd) = (ray.dot(ray), 2.0 * ray.dot(down), down.dot(down));
        let (rz, dz) = (ray.z, down.z);
        let (rs, ds) = (ray.dot(self.sun), down.dot(self.sun));
        // A chunk of rows at a time, in two passes: the first (square
        // roots and divisions, no look-ups or branches) vectorises, the
        // second takes the glow from the table and sums the terms.
        const CHUNK: usize = 64;
        let mut t = [0f32; CHUNK];
        let mut band = [0f32; CHUNK];
        let mut glow = [0i32; CHUNK];
        let mut disc = [0f32; CHUNK];
        for (rows, out) in rows.chunks(CHUNK).zip(out.chunks_mut(CHUNK)) {
            let n = rows.len();
            for ((((&b, t), band), glow), disc) in rows
                .iter()
                .zip(&mut t[..n])
                .zip(&mut band[..n])
                .zip(&mut glow[..n])
                .zip(&mut disc[..n])
            {
                let inv = 1.0 / (rr + b * (rd + b * dd)).sqrt();
                let up = ((rz + b * dz) * inv).max(0.0);
                let cos = (rs + b * ds) * inv;
                *t = (1.41 * up).min(1.0);
                // sin(theta / 2) from the cosine, without a trigonometric
                // call.
                let half = ((1.0 - cos) * 0.5).max(0.0).sqrt();
                *glow = (half * GLOW_STEPS as f32) as i32;
                // A low sun warms the horizon on its side of the sky.
                let low = (1.0 - up * 4.0).max(0.0);
                *band = low * low * (0.5 + 0.5 * cos);
                *disc = if cos > self.cos_disc { self.disc } else { 0.0 };
            }
            for ((((c, &t), &w), &g), &disc) in
                out.iter_mut().zip(&t).zip(&band).zip(&glow).zip(&disc)
            {
                let [clear_glow, haze_glow] = table[g as usize & GLOW_STEPS];
                for (k, c) in c.iter_mut().enumerate() {
                    *c = (self.horizon[k] - self.zenith_fall[k] * t
                        + self.glow[k] * clear_glow
                        + self.warm[k] * w
                        + self.haze[k] * haze_glow)
                        .max(0.0)
                        + disc;
                }
            }
        }
    }
}

/// The sun's glow over the clear sky (a narrow aureole and a broad one)
/// and in a veiling haze, by sin(theta / 2) in `GLOW_STEPS` even steps.
fn glow_table() -> &'static [[f32; 2]; GLOW_STEPS + 1] {
    static TABLE: std::sync::OnceLock<[[f32; 2]; GLOW_STEPS + 1]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        std::array::from_fn(|i| {
            let theta = 2.0 * (i as f32 / GLOW_STEPS as f32).asin();
            [
                0.9 * (-theta / 0.06).exp() + 0.25 * (-theta / 0.5).exp(),
                0.4 * (-theta / 0.35).exp(),
            ]
        })
    })
}

/// How far the light has reddened with a low sun, 0 (the sun above
/// `WARM_BELOW_DEG`) to 1 (on the horizon).
pub(super) fn warmth(light: &LightSpec) -> f32 {
    (1.0 - light.sun_elevation_deg / WARM_BELOW_DEG).clamp(0.0, 1.0) as f32
}
