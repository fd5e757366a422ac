//! Semantic regions of a mine: polygons that say what the ground is for
//! (haul road, ramp, intersection, loading, dumping, work zone, berm, no-go),
//! whether a truck may drive there and how fast. A [`Regions`] set answers
//! "which region is this point in" in a few edge tests, through an index of
//! the polygons' edges by horizontal band.

/// What a region is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RegionKind {
    /// A haul road's carriageway.
    HaulRoad,
    /// A stretch of haul road steeper than [`crate::world::RAMP_GRADE`].
    Ramp,
    /// Where roads meet.
    Intersection,
    /// The loading area at the face, where the excavator loads trucks.
    Loading,
    /// The dumping area at a dump edge or a stockpile.
    Dumping,
    /// A temporary work zone: closed to traffic.
    WorkZone,
    /// A berm (windrow) along a road edge: not to be driven on.
    Berm,
    /// Anywhere else a truck must not go (highwall toe, crest, pond).
    NoGo,
    /// An open pit's benched walls, from the toe of the lowest face to the
    /// rim: not to be driven on, and the lowest priority, so the ramps cut
    /// into them (and their berms) decide where they lie.
    PitWall,
}

impl RegionKind {
    /// Every kind, in the order of [`RegionKind::name`]'s documentation.
    pub const ALL: [RegionKind; 9] = [
        RegionKind::HaulRoad,
        RegionKind::Ramp,
        RegionKind::Intersection,
        RegionKind::Loading,
        RegionKind::Dumping,
        RegionKind::WorkZone,
        RegionKind::Berm,
        RegionKind::NoGo,
        RegionKind::PitWall,
    ];

    /// The name in map files (GeoJSON `kind`).
    pub fn name(self) -> &'static str {
        match self {
            RegionKind::HaulRoad => "haul_road",
            RegionKind::Ramp => "ramp",
            RegionKind::Intersection => "intersection",
            RegionKind::Loading => "loading",
            RegionKind::Dumping => "dumping",
            RegionKind::WorkZone => "work_zone",
            RegionKind::Berm => "berm",
            RegionKind::NoGo => "no_go",
            RegionKind::PitWall => "pit_wall",
        }
    }

    /// The kind a map file's name stands for.
    pub fn from_name(name: &str) -> Option<RegionKind> {
        RegionKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Whether a truck may drive in a region of this kind.
    pub fn traversable(self) -> bool {
        matches!(
            self,
            RegionKind::HaulRoad
                | RegionKind::Ramp
                | RegionKind::Intersection
                | RegionKind::Loading
                | RegionKind::Dumping
        )
    }

    /// Where regions overlap, the one of highest priority decides: a work
    /// zone on a road closes it, a ramp on a road sets its limit.
    pub fn priority(self) -> u8 {
        match self {
            RegionKind::PitWall => 0,
            RegionKind::HaulRoad => 1,
            RegionKind::Ramp => 2,
            RegionKind::Loading | RegionKind::Dumping => 3,
            RegionKind::Intersection => 4,
            RegionKind::Berm => 5,
            RegionKind::WorkZone => 6,
            RegionKind::NoGo => 7,
        }
    }
}

/// One region: a polygon (outer ring, then any holes; rings are open, the
/// first point not repeated) of a kind, with an optional speed limit.
#[derive(Clone, Debug, PartialEq)]
pub struct Region {
    /// Unique id within the map.
    pub id: String,
    /// What it is.
    pub kind: RegionKind,
    /// Rings of `[x, y]` world points (m): the outer boundary first.
    pub rings: Vec<Vec<[f64; 2]>>,
    /// Speed limit inside (km/h), where the region sets one.
    pub speed_limit_kmh: Option<f64>,
}

impl Region {
    /// Whether `(x, y)` is inside (even-odd over all rings, so holes work).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        self.rings
            .iter()
            .fold(false, |inside, ring| inside != ring_contains(ring, x, y))
    }
}

/// Whether `(x, y)` is inside one ring (even-odd).
pub fn ring_contains(ring: &[[f64; 2]], x: f64, y: f64) -> bool {
    let mut inside = false;
    for (i, a) in ring.iter().enumerate() {
        let b = ring[(i + 1) % ring.len()];
        if crosses(*a, b, x, y) {
            inside = !inside;
        }
    }
    inside
}

/// Whether edge `a`-`b` crosses the ray from `(x, y)` towards +x.
fn crosses(a: [f64; 2], b: [f64; 2], x: f64, y: f64) -> bool {
    (a[1] > y) != (b[1] > y) && x < a[0] + (y - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
}

/// An indexed polygon edge: its region and its two ends.
type BandEdge = (u32, [f64; 2], [f64; 2]);

/// Height of an index band (m).
const BAND_M: f64 = 4.0;

/// A set of regions with a point lookup.
#[derive(Clone, Debug, Default)]
pub struct Regions {
    regions: Vec<Region>,
    /// Lowest y of any vertex.
    y0: f64,
    /// Per band of `BAND_M`: (region, edge start, edge end), sorted by region.
    bands: Vec<Vec<BandEdge>>,
}

impl PartialEq for Regions {
    fn eq(&self, other: &Self) -> bool {
        self.regions == other.regions
    }
}

impl Regions {
    /// Indexes `regions`.
    pub fn new(regions: Vec<Region>) -> Regions {
        let ys = || {
            regions
                .iter()
                .flat_map(|r| r.rings.iter().flatten().map(|p| p[1]))
        };
        let y0 = ys().fold(f64::INFINITY, f64::min);
        let y1 = ys().fold(f64::NEG_INFINITY, f64::max);
        if !y0.is_finite() {
            return Regions::default();
        }
        let n = ((y1 - y0) / BAND_M).floor() as usize + 1;
        let mut bands = vec![Vec::new(); n];
        for (ri, r) in regions.iter().enumerate() {
            for ring in &r.rings {
                for (i, a) in ring.iter().enumerate() {
                    let b = ring[(i + 1) % ring.len()];
                    let lo = ((a[1].min(b[1]) - y0) / BAND_M).floor() as usize;
                    let hi = ((a[1].max(b[1]) - y0) / BAND_M).floor() as usize;
                    for band in &mut bands[lo..=hi.min(n - 1)] {
                        band.push((ri as u32, *a, b));
                    }
                }
            }
        }
        Regions { regions, y0, bands }
    }

    /// Every region, in map order.
    pub fn all(&self) -> &[Region] {
        &self.regions
    }

    /// The region `(x, y)` is in: of those containing it, the one of highest
    /// priority (a work zone over the road it closes, a ramp over its road),
    /// the first in map order among equals.
    pub fn at(&self, x: f64, y: f64) -> Option<&Region> {
        let band = (y - self.y0) / BAND_M;
        if band.is_nan() || band < 0.0 || band as usize >= self.bands.len() {
            return None;
        }
        let mut best: Option<u32> = None;
        let consider = |ri: u32, best: &mut Option<u32>| {
            let k = self.regions[ri as usize].kind.priority();
            if best.is_none_or(|b| k > self.regions[b as usize].kind.priority()) {
                *best = Some(ri);
            }
        };
        let mut current: Option<(u32, bool)> = None;
        for &(ri, a, b) in &self.bands[band as usize] {
            match current {
                Some((r, inside)) if r != ri => {
                    if inside {
                        consider(r, &mut best);
                    }
                    current = Some((ri, false));
                }
                None => current = Some((ri, false)),
                _ => {}
            }
            if crosses(a, b, x, y)
                && let Some((_, inside)) = current.as_mut()
            {
                *inside = !*inside;
            }
        }
        if let Some((r, true)) = current {
            consider(r, &mut best);
        }
        best.map(|b| &self.regions[b as usize])
    }

    /// Whether a truck may be at `(x, y)`: inside a traversable region and
    /// not inside a higher-priority closed one.
    pub fn traversable(&self, x: f64, y: f64) -> bool {
        self.at(x, y).is_some_and(|r| r.kind.traversable())
    }
}

/// A strip along a centreline between lateral offsets `inner` and `outer`
/// (m, positive left), as one ring: along the `inner` edge, back along the
/// `outer` one. Points are `(x, y, heading)`.
pub fn strip(points: &[(f64, f64, f64)], inner: f64, outer: f64) -> Vec<[f64; 2]> {
    let at = |&(x, y, h): &(f64, f64, f64), off: f64| [x - off * h.sin(), y + off * h.cos()];
    let mut ring: Vec<[f64; 2]> = points.iter().map(|p| at(p, inner)).collect();
    ring.extend(points.iter().rev().map(|p| at(p, outer)));
    ring
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(id: &str, kind: RegionKind, x0: f64, y0: f64, side: f64) -> Region {
        Region {
            id: id.into(),
            kind,
            rings: vec![vec![
                [x0, y0],
                [x0 + side, y0],
                [x0 + side, y0 + side],
                [x0, y0 + side],
            ]],
            speed_limit_kmh: None,
        }
    }

    #[test]
    fn lookup_picks_the_highest_priority_region_and_agrees_with_the_plain_test() {
        let mut road = square("road", RegionKind::HaulRoad, 0.0, 0.0, 100.0);
        // A hole: a pond in the middle of the road area.
        road.rings
            .push(vec![[40.0, 40.0], [60.0, 40.0], [60.0, 60.0], [40.0, 60.0]]);
        let regions = Regions::new(vec![
            road,
            square("ramp", RegionKind::Ramp, 10.0, 10.0, 20.0),
            square("works", RegionKind::WorkZone, 15.0, 15.0, 5.0),
        ]);
        let id = |x, y| regions.at(x, y).map(|r| r.id.as_str());
        assert_eq!(id(5.0, 5.0), Some("road"));
        assert_eq!(id(12.0, 12.0), Some("ramp"));
        assert_eq!(id(17.0, 17.0), Some("works"));
        assert_eq!(id(50.0, 50.0), None, "the hole is outside");
        assert_eq!(id(-1.0, 50.0), None);
        assert_eq!(id(50.0, 150.0), None);
        assert!(regions.traversable(12.0, 12.0));
        assert!(
            !regions.traversable(17.0, 17.0),
            "a work zone closes the road"
        );
        // The banded lookup gives what a plain test of every region gives.
        for i in 0..400 {
            let (x, y) = ((i * 37 % 130) as f64 - 10.3, (i * 53 % 120) as f64 - 5.7);
            let plain = regions
                .all()
                .iter()
                .filter(|r| r.contains(x, y))
                .max_by_key(|r| r.kind.priority())
                .map(|r| r.id.as_str());
            assert_eq!(id(x, y), plain, "at ({x}, {y})");
        }
    }

    #[test]
    fn kinds_round_trip_through_their_names() {
        for k in RegionKind::ALL {
            assert_eq!(RegionKind::from_name(k.name()), Some(k));
        }
        assert_eq!(RegionKind::from_name("road"), None);
    }

    #[test]
    fn a_strip_covers_its_band_of_the_centreline() {
        let pts: Vec<_> = (0..=50).map(|i| (i as f64, 0.0, 0.0)).collect();
        let r = Region {
            id: "s".into(),
            kind: RegionKind::Berm,
            rings: vec![strip(&pts, 2.0, 5.0)],
            speed_limit_kmh: None,
        };
        assert!(r.contains(25.0, 3.0));
        assert!(!r.contains(25.0, 1.0));
        assert!(!r.contains(25.0, -3.0));
        assert!(!r.contains(25.0, 6.0));
    }
}
