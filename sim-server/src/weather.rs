//! Weather as the sensors see it: clear, dust, fog, rain or night, each with
//! an intensity in [0, 1], turned into the quantities the sensor models use.
//!
//! - **Extinction** (1/m), from the meteorological visibility `V` by
//!   Koschmieder's law `alpha = 3.912 / V` (the distance at which contrast
//!   falls to 2 %). Fog runs from 1 km visibility (light) to 40 m (dense);
//!   dust from 2 km to 30 m and is densest near the ground, thinning with
//!   height above the road (scale height [`DUST_SCALE_HEIGHT_M`]); rain is
//!   nearly clear to a LiDAR (5 km to 600 m).
//! - **Dust plumes** behind moving haul trucks add their own extinction in
//!   a cloud trailing each truck, denser the faster it goes.
//! - **Night** changes nothing for a LiDAR (it brings its own light); it is
//!   for the cameras.
//!
//! Everything is a pure function of the scenario's weather and of the
//! positions it is asked about, so sensor noise stays deterministic under
//! the episode seed.

use serde::{Deserialize, Serialize};

/// What the weather is.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum WeatherKind {
    /// No degradation.
    #[default]
    Clear,
    /// Airborne dust, densest near the ground and behind moving trucks.
    Dust,
    /// Fog (water droplets).
    Fog,
    /// Rain.
    Rain,
    /// Night: no sunlight (cameras only).
    Night,
}

/// The scenario's weather.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct WeatherSpec {
    /// What it is.
    #[serde(default)]
    pub kind: WeatherKind,
    /// How strong, 0 (none) to 1 (the densest this model makes).
    #[serde(default)]
    pub intensity: f64,
}

/// Koschmieder's constant: `ln(1 / 0.02)`.
const KOSCHMIEDER: f64 = 3.912;
/// Height over which ambient dust thins by a factor e (m).
pub const DUST_SCALE_HEIGHT_M: f64 = 8.0;
/// Length of the plume behind a truck at 10 m/s (m).
const PLUME_LENGTH_M: f64 = 40.0;
/// Extinction inside a plume behind a truck at 10 m/s, before the
/// weather's own dust (1/m): about 15 m visibility.
const PLUME_EXTINCTION: f64 = 0.25;

/// A dust cloud trailing a moving truck, as a sphere in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plume {
    /// Centre (m).
    pub centre: [f64; 3],
    /// Radius (m).
    pub radius: f64,
    /// Extinction inside (1/m).
    pub extinction: f64,
}

impl WeatherSpec {
    /// Parses the command-line form `KIND` or `KIND:INTENSITY` (KIND one of
    /// clear, dust, fog, rain, night; INTENSITY in [0, 1], 0.5 when left
    /// out), e.g. `dust:0.8`.
    pub fn parse_cli(s: &str) -> Result<WeatherSpec, String> {
        let (kind, intensity) = match s.split_once(':') {
            Some((k, i)) => (
                k,
                i.parse::<f64>()
                    .map_err(|_| format!("weather intensity {i:?} is not a number"))?,
            ),
            None => (s, 0.5),
        };
        let kind = match kind {
            "clear" => WeatherKind::Clear,
            "dust" => WeatherKind::Dust,
            "fog" => WeatherKind::Fog,
            "rain" => WeatherKind::Rain,
            "night" => WeatherKind::Night,
            other => {
                return Err(format!(
                    "unknown weather {other:?} (expected clear, dust, fog, rain or night)"
                ));
            }
        };
        if !(0.0..=1.0).contains(&intensity) {
            return Err(format!("weather intensity {intensity} is not in [0, 1]"));
        }
        Ok(WeatherSpec { kind, intensity })
    }

    /// Meteorological visibility (m); infinite in clear weather and at night.
    pub fn visibility_m(&self) -> f64 {
        let i = self.intensity.clamp(0.0, 1.0);
        // Log-linear between the light and the dense end of each kind.
        let span = |light: f64, dense: f64| (light.ln() + i * (dense.ln() - light.ln())).exp();
        match self.kind {
            WeatherKind::Clear | WeatherKind::Night => f64::INFINITY,
            _ if i == 0.0 => f64::INFINITY,
            WeatherKind::Fog => span(1000.0, 40.0),
            WeatherKind::Dust => span(2000.0, 30.0),
            WeatherKind::Rain => span(5000.0, 600.0),
        }
    }

    /// Ambient extinction at the road surface (1/m).
    pub fn extinction(&self) -> f64 {
        let v = self.visibility_m();
        if v.is_finite() { KOSCHMIEDER / v } else { 0.0 }
    }

    /// Mean ambient extinction along a ray from height `z0` to `z1` above
    /// the ground (m), in 1/m. Dust thins with height; fog and rain do not.
    pub fn mean_extinction(&self, z0: f64, z1: f64) -> f64 {
        self.extinction_profile().mean(z0, z1)
    }

    /// The extinction's profile over height, worked out once for the
    /// many rays of a sweep or a frame (the visibility takes logarithms).
    pub fn extinction_profile(&self) -> Extinction {
        Extinction {
            ground: self.extinction(),
            dust: self.kind == WeatherKind::Dust,
        }
    }

    /// The plume behind a machine at `centre` heading `heading` (rad) at
    /// `speed` (m/s), `None` when it is too slow (or it is not dusty).
    pub fn plume_behind(&self, centre: [f64; 3], heading: f64, speed: f64) -> Option<Plume> {
        if self.kind != WeatherKind::Dust || self.intensity <= 0.0 || speed < 2.0 {
            return None;
        }
        let k = (speed / 10.0).min(2.0);
        let back = 10.0 + 0.5 * PLUME_LENGTH_M * k;
        Some(Plume {
            centre: [
                centre[0] - back * heading.cos(),
                centre[1] - back * heading.sin(),
                centre[2],
            ],
            radius: 0.5 * PLUME_LENGTH_M * k,
            extinction: PLUME_EXTINCTION * k * self.intensity.clamp(0.0, 1.0),
        })
    }
}

impl Plume {
    /// Length of the ray `origin + t * dir` (unit `dir`, `t` in [0, t_max])
    /// inside the plume, and where it enters (m).
    pub fn chord(&self, origin: [f64; 3], dir: [f64; 3], t_max: f64) -> Option<(f64, f64)> {
        let oc = [
            origin[0] - self.centre[0],
            origin[1] - self.centre[1],
            origin[2] - self.centre[2],
        ];
        let b = oc[0] * dir[0] + oc[1] * dir[1] + oc[2] * dir[2];
        let c = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - self.radius * self.radius;
        let disc = b * b - c;
        if disc <= 0.0 {
            return None;
        }
        let root = disc.sqrt();
        let (t0, t1) = ((-b - root).max(0.0), (-b + root).min(t_max));
        (t1 > t0).then_some((t1 - t0, t0))
    }
}

/// Ambient extinction over height ([`WeatherSpec::extinction_profile`]).
#[derive(Clone, Copy, Debug)]
pub struct Extinction {
    /// At the road surface (1/m).
    pub ground: f64,
    /// Thinning with height (dust); fog and rain are even.
    dust: bool,
}

impl Extinction {
    /// Whether the air attenuates anything (not in clear air or at
    /// night): the LiDAR's echoes and the cameras' view.
    pub fn any(&self) -> bool {
        self.ground > 0.0
    }

    /// Mean extinction along a ray from height `z0` to `z1` above the
    /// ground (m), in 1/m.
    pub fn mean(&self, z0: f64, z1: f64) -> f64 {
        let a = self.ground;
        if !self.dust || a == 0.0 {
            return a;
        }
        let h = DUST_SCALE_HEIGHT_M;
        let (z0, z1) = (z0.max(0.0), z1.max(0.0));
        if (z1 - z0).abs() < 1e-6 {
            return a * (-z0 / h).exp();
        }
        // Mean of a * exp(-z / h) over [z0, z1].
        a * h * ((-z0 / h).exp() - (-z1 / h).exp()) / (z1 - z0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn w(kind: WeatherKind, intensity: f64) -> WeatherSpec {
        WeatherSpec { kind, intensity }
    }

    #[test]
    fn visibility_falls_with_intensity_and_koschmieder_gives_the_extinction() {
        assert_eq!(w(WeatherKind::Clear, 1.0).extinction(), 0.0);
        assert_eq!(w(WeatherKind::Night, 1.0).extinction(), 0.0);
        assert_eq!(w(WeatherKind::Fog, 0.0).extinction(), 0.0);
        let dense = w(WeatherKind::Fog, 1.0);
        assert!((dense.visibility_m() - 40.0).abs() < 1e-9);
        assert!((dense.extinction() - 3.912 / 40.0).abs() < 1e-12);
        for kind in [WeatherKind::Dust, WeatherKind::Fog, WeatherKind::Rain] {
            let v: Vec<f64> = [0.1, 0.4, 0.7, 1.0]
                .iter()
                .map(|&i| w(kind, i).visibility_m())
                .collect();
            assert!(v.windows(2).all(|p| p[1] < p[0]), "{kind:?}: {v:?}");
        }
        // Contrast over the visibility distance is 2 %.
        let fog = w(WeatherKind::Fog, 0.5);
        let c = (-fog.extinction() * fog.visibility_m()).exp();
        assert!((c - 0.02).abs() < 1e-3, "{c}");
    }

    #[test]
    fn the_command_line_form_parses_and_bad_values_are_named() {
        assert_eq!(
            WeatherSpec::parse_cli("dust:0.8"),
            Ok(w(WeatherKind::Dust, 0.8))
        );
        assert_eq!(WeatherSpec::parse_cli("fog"), Ok(w(WeatherKind::Fog, 0.5)));
        for (bad, names) in [("smog:0.2", "smog"), ("dust:2", "2"), ("rain:x", "\"x\"")] {
            let e = WeatherSpec::parse_cli(bad).expect_err(bad);
            assert!(e.contains(names), "{e}");
        }
    }

    #[test]
    fn dust_is_densest_at_the_ground_and_fog_is_uniform() {
        let dust = w(WeatherKind::Dust, 0.8);
        let low = dust.mean_extinction(0.0, 1.0);
        let high = dust.mean_extinction(20.0, 21.0);
        assert!(low > 5.0 * high, "{low} vs {high}");
        // The mean over a span is between its ends.
        let mid = dust.mean_extinction(0.0, 20.0);
        assert!(mid < low && mid > high);
        let fog = w(WeatherKind::Fog, 0.8);
        assert_eq!(
            fog.mean_extinction(0.0, 1.0),
            fog.mean_extinction(30.0, 31.0)
        );
    }

    #[test]
    fn plumes_trail_fast_trucks_only_in_dust() {
        let dust = w(WeatherKind::Dust, 0.5);
        assert!(dust.plume_behind([0.0; 3], 0.0, 1.0).is_none());
        assert!(
            w(WeatherKind::Fog, 1.0)
                .plume_behind([0.0; 3], 0.0, 10.0)
                .is_none()
        );
        let p = dust
            .plume_behind([0.0, 0.0, 3.0], 0.0, 10.0)
            .expect("plume");
        assert!(
            p.centre[0] < -10.0 && p.centre[1].abs() < 1e-9,
            "behind: {p:?}"
        );
        // A ray along the axis through the plume: chord is its diameter.
        let (len, enter) = p
            .chord([-100.0, 0.0, 3.0], [1.0, 0.0, 0.0], 1000.0)
            .expect("hits");
        assert!((len - 2.0 * p.radius).abs() < 1e-9);
        assert!((enter - (100.0 + p.centre[0] - p.radius)).abs() < 1e-9);
        assert!(
            p.chord([-100.0, 50.0, 3.0], [1.0, 0.0, 0.0], 1000.0)
                .is_none()
        );
    }
}
