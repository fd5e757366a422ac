//! Map files: a mine as a digital elevation model and semantic regions, so
//! a drone survey can be driven, and a generated mine can be written out,
//! edited and read back. The format is documented in `docs/MAPS.md`:
//!
//! - `map.toml`, the manifest: the DEM's placement and height encoding, the
//!   regions file, the traffic side;
//! - the DEM, a 16-bit grayscale PNG (row 0 north), height =
//!   `height_offset_m + value * height_scale_m`, or a single-band GeoTIFF
//!   (a survey's DEM as GDAL writes it) placed by its own tags;
//! - the regions, a GeoJSON FeatureCollection in the DEM's metric
//!   coordinates: `Polygon`/`MultiPolygon` features with a `kind` (see
//!   [`RegionKind::name`]), an `id` and an optional `speed_limit_kmh`, and
//!   one `LineString` of kind `road_centreline` (3-D positions, with
//!   `half_width_m` and `speed_limit_kmh`) that the route and lanes follow.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::regions::{Region, RegionKind, Regions};
use crate::scenario::{JunctionPriority, MapSpec, RoadCondition, Scenario, TrafficSide};
use crate::world::{Lane, Route, RoutePoint, Surface, Terrain, World, lanes_of, resample};

/// The manifest's `format` value.
pub const FORMAT: &str = "mineloop-map/1";

/// A map that cannot be read or written; names the file and what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("map file {}: {message}", file.display())]
pub struct MapError {
    /// The file at fault.
    pub file: PathBuf,
    /// What is wrong, with the field or feature where there is one.
    pub message: String,
}

fn fail(file: &Path, message: impl Into<String>) -> MapError {
    MapError {
        file: file.to_path_buf(),
        message: message.into(),
    }
}

/// `map.toml`.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// Name of the site or scene.
    pub name: String,
    /// Which side the mine drives on.
    pub traffic_side: TrafficSide,
    /// Height of the berms along the road (m), for documentation and the
    /// scenario's road table.
    #[serde(default)]
    pub berm_height_m: f64,
    /// The elevation model.
    pub dem: DemSpec,
    /// The regions.
    pub regions: RegionsSpec,
}

/// `[dem]`: where the elevation model lies and how heights are encoded. A
/// PNG needs every field; a GeoTIFF's placement comes from its own tags
/// (fields given as well must agree with them) and its samples are metres
/// unless an offset or a step says otherwise.
#[derive(Clone, Debug, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DemSpec {
    /// The PNG (`.png`) or GeoTIFF (`.tif`, `.tiff`), relative to the
    /// manifest.
    pub file: String,
    /// x of the first column's centre (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub west_m: Option<f64>,
    /// y of the last row's centre (m): row 0 is the north edge.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub south_m: Option<f64>,
    /// Pixel spacing (m), the same along both axes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resolution_m: Option<f64>,
    /// Height of value 0 (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_offset_m: Option<f64>,
    /// Metres per step of the sample value.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_scale_m: Option<f64>,
}

/// How a map's elevation model is encoded.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DemFormat {
    /// A 16-bit grayscale PNG; the manifest places it and gives the step.
    #[default]
    Png,
    /// A single-band GeoTIFF placed by its own tags.
    GeoTiff,
}

impl DemFormat {
    /// The names `mineloop scene export --dem-format` takes.
    pub const NAMES: &[&str] = &["png", "geotiff"];

    /// The format called `name` (one of [`DemFormat::NAMES`]).
    pub fn from_name(name: &str) -> Option<DemFormat> {
        match name {
            "png" => Some(DemFormat::Png),
            "geotiff" => Some(DemFormat::GeoTiff),
            _ => None,
        }
    }

    /// The format of a DEM file, by its extension.
    fn of(file: &str) -> Option<DemFormat> {
        let ext = Path::new(file).extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "png" => Some(DemFormat::Png),
            "tif" | "tiff" => Some(DemFormat::GeoTiff),
            _ => None,
        }
    }
}

/// Where a map's DEM lies and how its samples become heights, resolved
/// from the manifest and, for a GeoTIFF, the file's own tags.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    /// x of the first column's centre (m).
    pub west_m: f64,
    /// y of the last (southern) row's centre (m).
    pub south_m: f64,
    /// Pixel spacing (m).
    pub resolution_m: f64,
    /// Height of sample value 0 (m).
    pub height_offset_m: f64,
    /// Metres per step of the sample value.
    pub height_scale_m: f64,
    /// The EPSG code of the DEM's projected CRS, where its GeoTIFF names
    /// one.
    pub epsg: Option<u16>,
}

/// `[regions]`.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RegionsSpec {
    /// The GeoJSON file, relative to the manifest.
    pub file: String,
}

/// The road centreline of a map, as its file gives it.
#[derive(Clone, Debug, PartialEq)]
pub struct Centreline {
    /// Vertices `[x, y, z]` (m).
    pub points: Vec<[f64; 3]>,
    /// Half of the carriageway (m): the narrowest, where `half_widths_m`
    /// gives each vertex its own.
    pub half_width_m: f64,
    /// Half of the carriageway at each vertex (m), where it varies (the
    /// generator widens curves).
    pub half_widths_m: Option<Vec<f64>>,
    /// Speed limit outside regions that set their own (km/h).
    pub speed_limit_kmh: f64,
}

impl Centreline {
    /// Length along the vertices (m).
    pub fn length(&self) -> f64 {
        self.points
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum()
    }
}

/// A junction's crossing road, as its file gives it: a straight
/// `LineString` of kind `crossing_centreline` that crosses the road
/// centreline (a crossroads) or ends on it (a T-junction).
#[derive(Clone, Debug, PartialEq)]
pub struct Crossing {
    /// Its index in the file's `features` (errors name it).
    pub feature: usize,
    /// Its vertices, width and speed limit.
    pub line: Centreline,
    /// The road with the right of way.
    pub priority: JunctionPriority,
    /// The share of machines that turn (`JunctionSpec::turn_share`);
    /// `None` for the default (0.3 at a T-junction, none at a crossroads).
    pub turn_share: Option<f64>,
    /// The site gives machines climbing to the box the right of way over
    /// those not climbing (`JunctionSpec::uphill_first`).
    pub uphill_first: bool,
}

/// A map read from its files.
#[derive(Clone, Debug)]
pub struct Map {
    /// The manifest.
    pub manifest: Manifest,
    /// The heightfield (square: a rectangular DEM is padded with its edge
    /// heights, and the padding has no region).
    pub terrain: Terrain,
    /// The regions.
    pub regions: Regions,
    /// The road the route follows.
    pub centreline: Centreline,
    /// The roads crossing it, a junction each, in file order.
    pub crossings: Vec<Crossing>,
    /// The drivable regions whose road is in a condition of its own (by
    /// id).
    pub conditions: Vec<(String, RoadCondition)>,
    /// The machines and obstacles that stand on the map (`machine`
    /// features): a face shovel at its face, parked trucks, boulders.
    pub machines: Vec<crate::world::Fixture>,
    /// The regions file (errors about the junction name it).
    pub regions_file: PathBuf,
    /// Where the simulator's origin lies in the map's own coordinates:
    /// the terrain, regions and centreline above are the map's less this
    /// ([`local_origin`]).
    pub origin_m: [f64; 2],
    /// The EPSG code of the map's projected CRS, where its GeoTIFF names
    /// one.
    pub epsg: Option<u16>,
}

/// A map this far or farther from its CRS's origin (m, at the DEM's
/// centre) is simulated about a local origin: in a UTM zone the
/// coordinates run to 10,000 km, where an `f32` (the sensors', the
/// renderer's, rapier's) keeps only half a metre.
pub const LOCAL_ORIGIN_BEYOND_M: f64 = 10_000.0;

/// The local origin of a DEM centred at `centre` (map coordinates): the
/// whole kilometre nearest its centre where that lies
/// [`LOCAL_ORIGIN_BEYOND_M`] or more from the CRS's origin, else the CRS's
/// own origin (a generated map's, say).
pub fn local_origin(centre: [f64; 2]) -> [f64; 2] {
    if centre[0].abs().max(centre[1].abs()) < LOCAL_ORIGIN_BEYOND_M {
        [0.0, 0.0]
    } else {
        centre.map(|c| (c / 1000.0).round() * 1000.0)
    }
}

/// Millimetres: coordinates in map files are rounded to them, so a map
/// written, read and written again gives the same bytes.
fn mm(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// Writes `world` as a map into `dir`: `map.toml`, the DEM (`dem.png`, or
/// `dem.tif` in float32 metres placed by its GeoTIFF tags) and
/// `regions.geojson`. Returns the manifest's path.
pub fn write(
    world: &World,
    name: &str,
    side: TrafficSide,
    berm_height_m: f64,
    dir: &Path,
    format: DemFormat,
) -> Result<PathBuf, MapError> {
    std::fs::create_dir_all(dir).map_err(|e| fail(dir, format!("cannot create: {e}")))?;
    // In the map's own coordinates: the world's plus its origin.
    let [ox, oy] = world.origin_m;
    let t = &world.terrain;
    let (lo, hi) = t
        .heights
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &h| {
            (a.min(h), b.max(h))
        });
    let offset = (lo as f64 * 100.0).floor() / 100.0;
    // Centimetres while they fit 16 bits (655 m of relief), else the range.
    let scale = if (hi as f64 - offset) / 0.01 < 65_535.0 {
        0.01
    } else {
        (hi as f64 - offset) / 65_535.0
    };
    let dem = match format {
        DemFormat::Png => DemSpec {
            file: "dem.png".into(),
            west_m: Some(t.x0 + ox),
            south_m: Some(t.y0 + oy),
            resolution_m: Some(t.res),
            height_offset_m: Some(offset),
            height_scale_m: Some(scale),
        },
        DemFormat::GeoTiff => DemSpec {
            file: "dem.tif".into(),
            ..Default::default()
        },
    };
    let manifest = Manifest {
        format: FORMAT.into(),
        name: name.into(),
        traffic_side: side,
        berm_height_m,
        dem,
        regions: RegionsSpec {
            file: "regions.geojson".into(),
        },
    };
    let dem_path = dir.join(&manifest.dem.file);
    match format {
        DemFormat::Png => {
            let mut data = Vec::with_capacity(t.n * t.n * 2);
            for &h in north_first(t) {
                let v = ((h as f64 - offset) / scale).round().clamp(0.0, 65_535.0) as u16;
                data.extend_from_slice(&v.to_be_bytes());
            }
            write_gray_png(&dem_path, (t.n, t.n), png::BitDepth::Sixteen, &data)?;
        }
        DemFormat::GeoTiff => {
            let heights: Vec<f32> = north_first(t).copied().collect();
            let mut at = georef_of(t);
            at.west_m += ox;
            at.north_m += oy;
            crate::geotiff::write(&dem_path, (t.n, t.n), &heights, at, world.epsg)
                .map_err(|e| fail(&dem_path, e))?;
        }
    }

    let mut features: Vec<Value> = world
        .regions
        .all()
        .iter()
        .map(|r| {
            let rings: Vec<Vec<[f64; 2]>> = r
                .rings
                .iter()
                .map(|ring| {
                    let mut v: Vec<[f64; 2]> = ring
                        .iter()
                        .map(|p| [mm(p[0] + ox), mm(p[1] + oy)])
                        .collect();
                    if let Some(first) = v.first().copied() {
                        v.push(first);
                    }
                    v
                })
                .collect();
            let mut props = json!({"id": r.id, "kind": r.kind.name()});
            if let Some(k) = r.speed_limit_kmh {
                props["speed_limit_kmh"] = json!(k);
            }
            if let Some((_, c)) = world.region_conditions.iter().find(|(id, _)| *id == r.id) {
                props["condition"] = serde_json::to_value(c).unwrap_or(Value::Null);
            }
            json!({
                "type": "Feature",
                "properties": props,
                "geometry": {"type": "Polygon", "coordinates": rings},
            })
        })
        .collect();
    let road = &world.road.points;
    let road_limit = world
        .regions
        .all()
        .iter()
        .find(|r| r.kind == RegionKind::HaulRoad)
        .and_then(|r| r.speed_limit_kmh)
        .or_else(|| road.first().map(|p| p.speed_limit * 3.6))
        .unwrap_or(0.0);
    let narrowest = road
        .iter()
        .map(|p| p.half_width)
        .fold(f64::INFINITY, f64::min);
    let mut props = json!({
        "id": "road",
        "kind": "road_centreline",
        "half_width_m": if narrowest.is_finite() { mm(narrowest) } else { 0.0 },
        "speed_limit_kmh": road_limit,
    });
    if road.iter().any(|p| mm(p.half_width) != mm(narrowest)) {
        props["half_widths_m"] = road.iter().map(|p| mm(p.half_width)).collect();
    }
    features.push(json!({
        "type": "Feature",
        "properties": props,
        "geometry": {
            "type": "LineString",
            "coordinates": road.iter().map(|p| [mm(p.x + ox), mm(p.y + oy), mm(p.z)]).collect::<Vec<_>>(),
        },
    }));
    // Each junction's crossing road: straight, so its two ends.
    for (k, j) in world.junctions.iter().enumerate() {
        let x = &j.crossing.points;
        let ends = [x[0], x[x.len() - 1]];
        // Its limit outside the box (its fastest point's): the region's
        // there, as the road's, or its own.
        let fastest = x
            .iter()
            .max_by(|p, q| p.speed_limit.total_cmp(&q.speed_limit))
            .expect("points");
        let limit = world
            .regions
            .at(fastest.x, fastest.y)
            .and_then(|r| r.speed_limit_kmh)
            .unwrap_or_else(|| (fastest.speed_limit * 3.6 * 1e6).round() / 1e6);
        let priority = match j.priority_road {
            Some(0) => "haul_road",
            Some(_) => "crossing",
            None => "none",
        };
        let mut props = json!({
            "id": if k == 0 { "crossing".to_string() } else { format!("crossing-{}", k + 1) },
            "kind": "crossing_centreline",
            "half_width_m": mm(ends[0].half_width),
            "speed_limit_kmh": limit,
            "priority": priority,
            "turn_share": j.turn_share,
        });
        if j.uphill_first {
            props["uphill_first"] = json!(true);
        }
        features.push(json!({
            "type": "Feature",
            "properties": props,
            "geometry": {
                "type": "LineString",
                "coordinates": ends.iter().map(|p| [mm(p.x + ox), mm(p.y + oy), mm(p.z)]).collect::<Vec<_>>(),
            },
        }));
    }
    // The machines and obstacles that stand: the face shovel, a parked
    // truck.
    for (k, f) in world.fixtures.iter().enumerate() {
        features.push(json!({
            "type": "Feature",
            "properties": {
                "id": format!("machine-{}", k + 1),
                "kind": "machine",
                "machine": machine_name(f.kind),
                "heading_deg": (f.heading.to_degrees() * 1e6).round() / 1e6,
            },
            "geometry": {
                "type": "Point",
                "coordinates": [mm(f.base[0] + ox), mm(f.base[1] + oy), mm(f.base[2])],
            },
        }));
    }
    let mut geo = json!({"type": "FeatureCollection", "name": name, "features": features});
    // Where the map came in a named CRS, say so as GDAL does, so that a GIS
    // places the layer without being told.
    if let Some(code) = world.epsg {
        geo["crs"] = json!({"type": "name", "properties": {"name": format!("urn:ogc:def:crs:EPSG::{code}")}});
    }
    let geo_path = dir.join(&manifest.regions.file);
    let text = serde_json::to_string(&geo).map_err(|e| fail(&geo_path, e.to_string()))?;
    std::fs::write(&geo_path, text + "\n").map_err(|e| fail(&geo_path, e.to_string()))?;

    let path = dir.join("map.toml");
    let body = toml::to_string(&manifest).map_err(|e| fail(&path, e.to_string()))?;
    let header = "# A MineLoop map (docs/MAPS.md): the elevation model and the semantic\n\
                  # regions of one mine, in one metric coordinate system.\n";
    std::fs::write(&path, format!("{header}{body}")).map_err(|e| fail(&path, e.to_string()))?;
    Ok(path)
}

/// Writes the world of `scn` under `seed` as a map into `dir`, with a
/// `scenario.toml` beside it that drives the same episode on the map (the
/// scenario's traffic, weather, sensors and limits; the road's condition in
/// its `[map]` table). Returns the scenario file's path.
pub fn export(
    scn: &Scenario,
    seed: u64,
    dir: &Path,
    format: DemFormat,
) -> Result<PathBuf, MapError> {
    // The map is the mine without the scenario's work zones: the exported
    // scenario keeps them, and adds them (cones and regions) on the map.
    let mut bare = scn.clone();
    bare.work_zone.clear();
    let world = crate::world::generate(&bare, seed).map_err(|e| fail(dir, e.to_string()))?;
    let name = format!("{}-map", scn.name);
    write(
        &world,
        &name,
        scn.road.traffic_side,
        scn.road.berm_height_m,
        dir,
        format,
    )?;
    let mut on_map = scn.clone();
    // The map holds the pads, the face and the dump edge as terrain and
    // regions, the face shovel as a machine, and the route as its
    // centreline. With both pads the scenario keeps them, to run the
    // load-haul-dump cycle's bays on the map's pads.
    if world.bays.is_empty() {
        on_map.loading_area = None;
        on_map.dumping_area = None;
    }
    // And the pit as its terrain and its walls' region, and the junction
    // as its crossing road's centreline (with its priority and share of
    // turns) and regions.
    on_map.pit = None;
    on_map.junction.clear();
    on_map.name = name;
    on_map.seed = seed;
    on_map.map = Some(MapSpec {
        file: "map.toml".into(),
        condition: scn.road.condition,
    });
    let path = dir.join("scenario.toml");
    let header = format!(
        "# {} (seed {seed}) on its exported map: `mineloop run --scenario {}`.\n",
        scn.name,
        path.display()
    );
    std::fs::write(&path, header + &on_map.to_toml()).map_err(|e| fail(&path, e.to_string()))?;
    Ok(path)
}

/// The terrain's heights in a DEM file's order: row 0 is the north edge.
fn north_first(t: &Terrain) -> impl Iterator<Item = &f32> {
    (0..t.n)
        .rev()
        .flat_map(|iy| &t.heights[iy * t.n..(iy + 1) * t.n])
}

/// Where the terrain's grid lies, as a GeoTIFF places it.
fn georef_of(t: &Terrain) -> crate::geotiff::Georef {
    crate::geotiff::Georef {
        west_m: t.x0,
        north_m: t.y0 + (t.n - 1) as f64 * t.res,
        resolution_m: t.res,
    }
}

/// Writes a grayscale PNG of `size` pixels from `data` (big-endian samples
/// at 16 bits).
fn write_gray_png(
    path: &Path,
    size: (usize, usize),
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), MapError> {
    let f = std::fs::File::create(path).map_err(|e| fail(path, e.to_string()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), size.0 as u32, size.1 as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(depth);
    enc.write_header()
        .and_then(|mut w| w.write_image_data(data).and_then(|()| w.finish()))
        .map_err(|e| fail(path, e.to_string()))
}

/// Reads the manifest alone.
pub fn read_manifest(path: &Path) -> Result<Manifest, MapError> {
    let text =
        std::fs::read_to_string(path).map_err(|e| fail(path, format!("cannot read: {e}")))?;
    let m: Manifest = toml::from_str(&text).map_err(|e| fail(path, e.to_string()))?;
    if m.format != FORMAT {
        return Err(fail(
            path,
            format!("format is {:?}; this build reads {FORMAT:?}", m.format),
        ));
    }
    let d = &m.dem;
    for (field, v) in [
        ("dem.resolution_m", d.resolution_m),
        ("dem.height_scale_m", d.height_scale_m),
    ] {
        if v.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
            return Err(fail(path, format!("{field} must be a positive number")));
        }
    }
    for (field, v) in [
        ("dem.west_m", d.west_m),
        ("dem.south_m", d.south_m),
        ("dem.height_offset_m", d.height_offset_m),
    ] {
        if v.is_some_and(|v| !v.is_finite()) {
            return Err(fail(path, format!("{field} must be a number")));
        }
    }
    if DemFormat::of(&d.file).is_none() {
        return Err(fail(
            path,
            format!(
                "dem.file {:?} is neither a PNG (.png) nor a GeoTIFF (.tif, .tiff)",
                d.file
            ),
        ));
    }
    if !(0.0..=10.0).contains(&m.berm_height_m) {
        return Err(fail(path, "berm_height_m must be between 0 and 10 m"));
    }
    Ok(m)
}

fn beside(manifest: &Path, file: &str) -> PathBuf {
    manifest.parent().unwrap_or(Path::new(".")).join(file)
}

/// A map without its heights: what a scenario needs to know of it (the
/// terrain's placement and size, the road) and the regions, all checked,
/// with the DEM's header read but its pixels not decoded.
#[derive(Clone, Debug)]
pub struct Outline {
    /// The manifest.
    pub manifest: Manifest,
    /// Where the DEM lies and how its samples become heights.
    pub placement: Placement,
    /// The DEM's width and height (pixels).
    pub dem_pixels: (usize, usize),
    /// The regions, in file order.
    pub regions: Vec<Region>,
    /// The road the route follows.
    pub centreline: Centreline,
    /// The roads crossing it, a junction each, in file order.
    pub crossings: Vec<Crossing>,
    /// The drivable regions whose road is in a condition of its own (by
    /// id), over the scenario's `[map] condition`.
    pub conditions: Vec<(String, RoadCondition)>,
    /// The machines standing on the map, in file order (`z` NaN where the
    /// feature gives none: the DEM's height there).
    pub machines: Vec<crate::world::Fixture>,
}

impl Outline {
    /// Nodes a side of the square terrain (a rectangular DEM is padded).
    pub fn terrain_nodes(&self) -> usize {
        self.dem_pixels.0.max(self.dem_pixels.1)
    }

    /// Side of the square terrain (m).
    pub fn terrain_size_m(&self) -> f64 {
        self.placement.resolution_m * (self.terrain_nodes() - 1) as f64
    }

    /// Every vertex of the road centreline and of the crossing road: its
    /// feature's kind, its index and the vertex.
    fn vertices(&self) -> impl Iterator<Item = (&'static str, usize, &[f64; 3])> {
        let lines = std::iter::once(("road_centreline", &self.centreline)).chain(
            self.crossings
                .iter()
                .map(|c| ("crossing_centreline", &c.line)),
        );
        lines.flat_map(|(name, l)| l.points.iter().enumerate().map(move |(i, p)| (name, i, p)))
    }
}

/// Reads a map's manifest, its DEM's header and its regions, and checks
/// that the centreline lies on the DEM.
pub fn outline(path: &Path) -> Result<Outline, MapError> {
    let manifest = read_manifest(path)?;
    let (_, dem_pixels, placement) = open_dem(path, &manifest.dem)?;
    let geo_path = beside(path, &manifest.regions.file);
    let RegionsFile {
        regions,
        centreline,
        crossings,
        crs,
        conditions,
        machines,
    } = read_regions(&geo_path)?;
    match (crs, placement.epsg) {
        (Some(GeoCrs::Degrees(name)), _) => {
            return Err(fail(
                &geo_path,
                format!(
                    "is in longitude and latitude (crs {name}); the regions must be in the DEM's metres: \
                     save the layer in the DEM's CRS (e.g. ogr2ogr -t_srs EPSG:32750 out.geojson in.geojson)"
                ),
            ));
        }
        (Some(GeoCrs::Epsg(g)), Some(d)) if g != d => {
            return Err(fail(
                &geo_path,
                format!(
                    "is in EPSG:{g} and the DEM in EPSG:{d}: save the layer in the DEM's CRS \
                     (ogr2ogr -t_srs EPSG:{d} out.geojson in.geojson)"
                ),
            ));
        }
        _ => {}
    }
    let o = Outline {
        manifest,
        placement,
        dem_pixels,
        regions,
        centreline,
        crossings,
        conditions,
        machines,
    };
    let (x0, y0, size) = (o.placement.west_m, o.placement.south_m, o.terrain_size_m());
    let on_dem = |p: [f64; 3]| (x0..=x0 + size).contains(&p[0]) && (y0..=y0 + size).contains(&p[1]);
    for (line, i, p) in o.vertices() {
        if !on_dem(*p) {
            let degrees = if looks_like_degrees(p[0], p[1]) {
                " (it looks like longitude and latitude: the regions must be in the DEM's metres)"
            } else {
                ""
            };
            return Err(fail(
                &geo_path,
                format!(
                    "{line} vertex {i} ({:.1}, {:.1}) lies outside the DEM{degrees}",
                    p[0], p[1]
                ),
            ));
        }
    }
    for (k, m) in o.machines.iter().enumerate() {
        let p = m.base;
        if !on_dem(p) {
            return Err(fail(
                &geo_path,
                format!(
                    "machine {} ({}, the file's machine features counted from 1) at ({:.1}, {:.1}) lies outside the DEM",
                    k + 1,
                    machine_name(m.kind),
                    p[0],
                    p[1]
                ),
            ));
        }
    }
    Ok(o)
}

/// Reads a whole map from its manifest.
pub fn read(path: &Path) -> Result<Map, MapError> {
    let o = outline(path)?;
    let (mut terrain, missing) = read_dem(path, &o.manifest.dem)?;
    let dem_path = beside(path, &o.manifest.dem.file);
    // A survey's no-data pixels may lie around the site, never under the
    // road the route follows.
    let no_data = |p: [f64; 3]| {
        let (ix, iy) = (
            ((p[0] - terrain.x0) / terrain.res).round() as usize,
            ((p[1] - terrain.y0) / terrain.res).round() as usize,
        );
        missing[iy.min(terrain.n - 1) * terrain.n + ix.min(terrain.n - 1)]
    };
    for (line, i, p) in o.vertices() {
        if no_data(*p) {
            return Err(fail(
                &dem_path,
                format!(
                    "has no data under {line} vertex {i} ({:.1}, {:.1})",
                    p[0], p[1]
                ),
            ));
        }
    }
    // Nor under a machine that takes its height from the DEM.
    for (k, m) in o.machines.iter().enumerate() {
        let p = m.base;
        if !p[2].is_finite() && no_data(p) {
            return Err(fail(
                &dem_path,
                format!(
                    "has no data under machine {} ({}) at ({:.1}, {:.1}), which gives no height: give it one (a third coordinate)",
                    k + 1,
                    machine_name(m.kind),
                    p[0],
                    p[1]
                ),
            ));
        }
    }
    // About a local origin where the map's coordinates are large.
    let half = (terrain.n - 1) as f64 * terrain.res / 2.0;
    let origin = local_origin([terrain.x0 + half, terrain.y0 + half]);
    terrain.x0 -= origin[0];
    terrain.y0 -= origin[1];
    let mut regions = o.regions;
    for p in regions
        .iter_mut()
        .flat_map(|r| r.rings.iter_mut().flatten())
    {
        p[0] -= origin[0];
        p[1] -= origin[1];
    }
    let mut centreline = o.centreline;
    let mut crossings = o.crossings;
    let mut machines = o.machines;
    for m in &mut machines {
        m.base[0] -= origin[0];
        m.base[1] -= origin[1];
        if !m.base[2].is_finite() {
            m.base[2] = terrain.height_at(m.base[0], m.base[1]);
        }
    }
    let lines = std::iter::once(&mut centreline).chain(crossings.iter_mut().map(|c| &mut c.line));
    for p in lines.flat_map(|l| l.points.iter_mut()) {
        p[0] -= origin[0];
        p[1] -= origin[1];
    }
    Ok(Map {
        regions_file: beside(path, &o.manifest.regions.file),
        manifest: o.manifest,
        terrain,
        regions: Regions::new(regions),
        centreline,
        crossings,
        conditions: o.conditions,
        machines,
        origin_m: origin,
        epsg: o.placement.epsg,
    })
}

/// Largest DEM side (pixels).
const MAX_DEM_SIDE: usize = 4097;

/// A DEM opened, its header read.
enum Dem {
    Png(Box<PngReader>),
    Tiff(Box<crate::geotiff::Dem>),
}

/// Opens the DEM of the manifest at `manifest` and checks its header (a
/// 16-bit grayscale PNG or a single-band GeoTIFF, 2 to 4097 pixels a
/// side). Returns it ready for the pixels, its size, and its placement.
fn open_dem(manifest: &Path, spec: &DemSpec) -> Result<(Dem, (usize, usize), Placement), MapError> {
    let path = beside(manifest, &spec.file);
    let given = |field: &str, v: Option<f64>| -> Result<f64, MapError> {
        v.ok_or_else(|| {
            fail(
                manifest,
                format!("dem.{field} is missing: a PNG DEM is placed and scaled by the manifest"),
            )
        })
    };
    match DemFormat::of(&spec.file) {
        Some(DemFormat::Png) | None => {
            let (reader, size) = open_png(&path)?;
            let placement = Placement {
                west_m: given("west_m", spec.west_m)?,
                south_m: given("south_m", spec.south_m)?,
                resolution_m: given("resolution_m", spec.resolution_m)?,
                height_offset_m: given("height_offset_m", spec.height_offset_m)?,
                height_scale_m: given("height_scale_m", spec.height_scale_m)?,
                epsg: None,
            };
            Ok((Dem::Png(Box::new(reader)), size, placement))
        }
        Some(DemFormat::GeoTiff) => {
            let dem = crate::geotiff::Dem::open(&path, MAX_DEM_SIDE).map_err(|e| fail(&path, e))?;
            let (w, h) = dem.size;
            let tags = dem.georef.map(|g| {
                [
                    g.west_m,
                    g.north_m - (h - 1) as f64 * g.resolution_m,
                    g.resolution_m,
                ]
            });
            let mut at = [0.0; 3];
            for (k, (field, v)) in [
                ("west_m", spec.west_m),
                ("south_m", spec.south_m),
                ("resolution_m", spec.resolution_m),
            ]
            .into_iter()
            .enumerate()
            {
                at[k] = match (v, tags) {
                    (Some(v), Some(t)) if (v - t[k]).abs() > 1e-3 => {
                        return Err(fail(
                            manifest,
                            format!(
                                "dem.{field} = {v} disagrees with {}'s GeoTIFF tags ({}): leave it out or correct it",
                                spec.file, t[k]
                            ),
                        ));
                    }
                    (_, Some(t)) => t[k],
                    (Some(v), None) => v,
                    (None, None) => {
                        return Err(fail(
                            manifest,
                            format!(
                                "dem.{field} is missing and {} has no GeoTIFF placement (ModelPixelScaleTag and ModelTiepointTag)",
                                spec.file
                            ),
                        ));
                    }
                };
            }
            // Heights in feet need the scale that says so.
            if let (Some(u), None) = (dem.crs.vertical_unit_m, spec.height_scale_m) {
                return Err(fail(
                    &path,
                    format!(
                        "has its heights in feet (VerticalUnitsGeoKey): set dem.height_scale_m = {u:.7} in the manifest"
                    ),
                ));
            }
            let placement = Placement {
                west_m: at[0],
                south_m: at[1],
                resolution_m: at[2],
                height_offset_m: spec.height_offset_m.unwrap_or(0.0),
                height_scale_m: spec.height_scale_m.unwrap_or(1.0),
                epsg: dem.crs.epsg,
            };
            Ok((Dem::Tiff(Box::new(dem)), (w, h), placement))
        }
    }
}

type PngReader = png::Reader<std::io::BufReader<std::fs::File>>;

/// Opens a PNG DEM and checks its header: 16-bit grayscale, 2 to 4097
/// pixels a side.
fn open_png(path: &Path) -> Result<(PngReader, (usize, usize)), MapError> {
    let f = std::fs::File::open(path).map_err(|e| fail(path, format!("cannot read: {e}")))?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(f));
    dec.set_transformations(png::Transformations::IDENTITY);
    let reader = dec
        .read_info()
        .map_err(|e| fail(path, format!("not a PNG: {e}")))?;
    let info = reader.info();
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Sixteen {
        return Err(fail(
            path,
            format!(
                "is {:?} at {:?} bits; a DEM is a 16-bit grayscale PNG",
                info.color_type, info.bit_depth
            ),
        ));
    }
    let (w, h) = (info.width as usize, info.height as usize);
    if w < 2 || h < 2 || w.max(h) > MAX_DEM_SIDE {
        return Err(fail(
            path,
            format!("is {w} x {h}; a DEM is 2 to {MAX_DEM_SIDE} pixels a side"),
        ));
    }
    Ok((reader, (w, h)))
}

/// The terrain of the DEM of the manifest at `manifest`, and which of its
/// nodes had no data (a GeoTIFF's no-data value, or a sample that is not a
/// number): those take the lowest height of the rest.
fn read_dem(manifest: &Path, spec: &DemSpec) -> Result<(Terrain, Vec<bool>), MapError> {
    let path = beside(manifest, &spec.file);
    let (dem, (w, h), p) = open_dem(manifest, spec)?;
    // Samples, row 0 (north) first.
    let samples: Vec<f64> = match dem {
        Dem::Png(mut reader) => {
            let size = reader
                .output_buffer_size()
                .ok_or_else(|| fail(&path, "the image is too large"))?;
            let mut buf = vec![0u8; size];
            reader
                .next_frame(&mut buf)
                .map_err(|e| fail(&path, format!("cannot decode: {e}")))?;
            buf.chunks_exact(2)
                .take(w * h)
                .map(|b| u16::from_be_bytes([b[0], b[1]]) as f64)
                .collect()
        }
        Dem::Tiff(t) => t.samples().map_err(|e| fail(&path, e))?,
    };
    let n = w.max(h);
    let mut heights = vec![0f32; n * n];
    let mut missing = vec![false; n * n];
    let mut lowest = f32::INFINITY;
    for iy in 0..n {
        // The last row of the image is `south_m`; past the image (a
        // rectangular DEM) the edge row or column repeats.
        let row = (h - 1).saturating_sub(iy.min(h - 1));
        for ix in 0..n {
            let v = samples[row * w + ix.min(w - 1)];
            let k = iy * n + ix;
            if v.is_nan() {
                missing[k] = true;
            } else {
                heights[k] = (p.height_offset_m + v * p.height_scale_m) as f32;
                lowest = lowest.min(heights[k]);
            }
        }
    }
    let holes = samples.iter().filter(|v| v.is_nan()).count();
    if holes == samples.len() {
        return Err(fail(&path, "has no data at all"));
    }
    if holes > 0 {
        tracing::warn!(
            "{}: {holes} of {} pixels have no data; they take the lowest height, {lowest:.2} m",
            path.display(),
            samples.len()
        );
        for (h, _) in heights.iter_mut().zip(&missing).filter(|(_, m)| **m) {
            *h = lowest;
        }
    }
    Ok((
        Terrain {
            n,
            res: p.resolution_m,
            x0: p.west_m,
            y0: p.south_m,
            heights,
            surface: vec![Surface::Rock; n * n],
            condition: Vec::new(),
        },
        missing,
    ))
}

/// Whether a position could be a longitude and a latitude (a layer saved
/// in WGS 84 rather than the DEM's metres).
fn looks_like_degrees(x: f64, y: f64) -> bool {
    x.abs() <= 180.0 && y.abs() <= 90.0
}

/// A GeoJSON file's `crs` member (GDAL writes one; RFC 7946 dropped it).
#[derive(Clone, Debug, PartialEq)]
enum GeoCrs {
    /// A projected CRS by its EPSG code.
    Epsg(u16),
    /// Longitude and latitude (`CRS84`, `EPSG:4326`), named as the file
    /// names it.
    Degrees(String),
}

/// Reads `crs.properties.name` (`urn:ogc:def:crs:EPSG::32750`,
/// `EPSG:32750`, `urn:ogc:def:crs:OGC:1.3:CRS84`); `None` without one or
/// where the name is not one of these.
fn geo_crs(geo: &Value) -> Option<GeoCrs> {
    let name = geo.get("crs")?.get("properties")?.get("name")?.as_str()?;
    if name.ends_with("CRS84") {
        return Some(GeoCrs::Degrees(name.to_string()));
    }
    let (_, code) = name.rsplit_once(':')?;
    let code: u16 = code.parse().ok()?;
    // EPSG:4326 (WGS 84) and the other common geographic CRSs a GIS tool
    // saves in: ETRS89, GDA94, GDA2020, NAD83, SIRGAS 2000.
    if [4326, 4258, 4283, 7844, 4269, 4674].contains(&code) {
        Some(GeoCrs::Degrees(name.to_string()))
    } else {
        Some(GeoCrs::Epsg(code))
    }
}

/// What a regions file holds: its regions, the road centreline, the
/// junction's crossing road if any, and its CRS.
struct RegionsFile {
    regions: Vec<Region>,
    centreline: Centreline,
    crossings: Vec<Crossing>,
    crs: Option<GeoCrs>,
    conditions: Vec<(String, RoadCondition)>,
    machines: Vec<crate::world::Fixture>,
}

/// The `machine` property's names of the kinds a map may stand on it.
const MACHINE_NAMES: [(crate::traffic::MachineKind, &str); 8] = {
    use crate::traffic::MachineKind as K;
    [
        (K::Excavator, "excavator"),
        (K::WheelLoader, "wheel-loader"),
        (K::HaulTruck, "haul-truck"),
        (K::LightVehicle, "light-vehicle"),
        (K::BrokenDownTruck, "broken-down-truck"),
        (K::Boulder, "boulder"),
        (K::FallenMaterial, "fallen-material"),
        (K::Cone, "cone"),
    ]
};

fn machine_name(kind: crate::traffic::MachineKind) -> &'static str {
    MACHINE_NAMES
        .iter()
        .find(|(k, _)| *k == kind)
        .map_or("machine", |(_, n)| n)
}

fn read_regions(path: &Path) -> Result<RegionsFile, MapError> {
    let text =
        std::fs::read_to_string(path).map_err(|e| fail(path, format!("cannot read: {e}")))?;
    let geo: Value =
        serde_json::from_str(&text).map_err(|e| fail(path, format!("not JSON: {e}")))?;
    if geo.get("type").and_then(Value::as_str) != Some("FeatureCollection") {
        return Err(fail(path, "is not a GeoJSON FeatureCollection (\"type\")"));
    }
    let features = geo
        .get("features")
        .and_then(Value::as_array)
        .ok_or_else(|| fail(path, "has no \"features\" array"))?;
    let mut regions: Vec<Region> = Vec::new();
    let mut centreline: Option<Centreline> = None;
    let mut crossings: Vec<Crossing> = Vec::new();
    let mut conditions: Vec<(String, RoadCondition)> = Vec::new();
    let mut machines = Vec::new();
    for (i, f) in features.iter().enumerate() {
        let at = |what: &str| format!("features[{i}].{what}");
        let bad = |what: &str, msg: &str| fail(path, format!("{} {msg}", at(what)));
        let props = f
            .get("properties")
            .ok_or_else(|| bad("properties", "is missing"))?;
        let kind = props
            .get("kind")
            .and_then(Value::as_str)
            .ok_or_else(|| bad("properties.kind", "is missing or not a string"))?;
        let geom = f
            .get("geometry")
            .ok_or_else(|| bad("geometry", "is missing"))?;
        let gtype = geom.get("type").and_then(Value::as_str).unwrap_or("");
        let coords = geom
            .get("coordinates")
            .ok_or_else(|| bad("geometry.coordinates", "is missing"))?;
        let number = |name: &str| -> Result<Option<f64>, MapError> {
            match props.get(name) {
                None | Some(Value::Null) => Ok(None),
                Some(v) => match v.as_f64() {
                    Some(x) if x.is_finite() && x > 0.0 => Ok(Some(x)),
                    _ => Err(bad(
                        &format!("properties.{name}"),
                        "must be a positive number",
                    )),
                },
            }
        };
        if kind == "machine" {
            if gtype != "Point" {
                return Err(bad("geometry.type", "must be Point for a machine"));
            }
            let p = position(coords).ok_or_else(|| {
                bad(
                    "geometry.coordinates",
                    "must be an [x, y] or [x, y, z] position",
                )
            })?;
            let name = props
                .get("machine")
                .and_then(Value::as_str)
                .ok_or_else(|| bad("properties.machine", "is missing or not a string"))?;
            let machine = MACHINE_NAMES
                .iter()
                .find(|(_, n)| *n == name)
                .map(|(k, _)| *k)
                .ok_or_else(|| {
                    let names: Vec<_> = MACHINE_NAMES.iter().map(|(_, n)| *n).collect();
                    bad(
                        "properties.machine",
                        &format!("{name:?} is not one of {}", names.join(", ")),
                    )
                })?;
            let heading = props
                .get("heading_deg")
                .and_then(Value::as_f64)
                .filter(|h| h.is_finite())
                .ok_or_else(|| {
                    bad(
                        "properties.heading_deg",
                        "is missing or not a number (degrees anticlockwise from east, the way it faces)",
                    )
                })?;
            machines.push(crate::world::Fixture {
                kind: machine,
                base: p,
                heading: heading.to_radians(),
            });
            continue;
        }
        if kind == "road_centreline" || kind == "crossing_centreline" {
            if gtype != "LineString" {
                return Err(bad(
                    "geometry.type",
                    &format!("must be LineString for a {kind}"),
                ));
            }
            let points = positions(coords)
                .ok_or_else(|| bad("geometry.coordinates", "must be [x, y, z] positions"))?;
            if points.len() < 2 {
                return Err(bad("geometry.coordinates", "needs at least two positions"));
            }
            let half_widths_m = match props.get("half_widths_m") {
                None | Some(Value::Null) => None,
                Some(_) if kind == "crossing_centreline" => {
                    return Err(bad(
                        "properties.half_widths_m",
                        "is for the road_centreline; a crossing road has one half_width_m",
                    ));
                }
                Some(v) => {
                    let widths: Option<Vec<f64>> = v.as_array().and_then(|a| {
                        a.iter()
                            .map(|w| w.as_f64().filter(|x| x.is_finite() && *x > 0.0))
                            .collect()
                    });
                    match widths {
                        Some(w) if w.len() == points.len() => Some(w),
                        _ => {
                            return Err(bad(
                                "properties.half_widths_m",
                                &format!(
                                    "must be an array of {} positive numbers, one for each position",
                                    points.len()
                                ),
                            ));
                        }
                    }
                }
            };
            let c = Centreline {
                points,
                half_widths_m,
                half_width_m: number("half_width_m")?
                    .ok_or_else(|| bad("properties.half_width_m", "is missing"))?,
                speed_limit_kmh: number("speed_limit_kmh")?
                    .ok_or_else(|| bad("properties.speed_limit_kmh", "is missing"))?,
            };
            if c.length() < 20.0 {
                let degrees = c.points.iter().all(|p| looks_like_degrees(p[0], p[1]));
                return Err(bad(
                    "geometry.coordinates",
                    if degrees {
                        "is shorter than 20 m (its positions look like longitude and latitude: the regions must be in the DEM's metres)"
                    } else {
                        "is shorter than 20 m"
                    },
                ));
            }
            if kind == "road_centreline" {
                if centreline.is_some() {
                    return Err(bad(
                        "properties.kind",
                        "is a second road_centreline; a map has one",
                    ));
                }
                centreline = Some(c);
                continue;
            }
            let priority = match props.get("priority") {
                None | Some(Value::Null) => JunctionPriority::HaulRoad,
                Some(v) => match v.as_str() {
                    Some("haul_road") => JunctionPriority::HaulRoad,
                    Some("crossing") => JunctionPriority::Crossing,
                    Some("none") => JunctionPriority::None,
                    _ => {
                        return Err(bad(
                            "properties.priority",
                            &format!(
                                "is {v}; it is one of \"haul_road\", \"crossing\" or \"none\""
                            ),
                        ));
                    }
                },
            };
            let turn_share = match props.get("turn_share") {
                None | Some(Value::Null) => None,
                Some(v) => match v.as_f64() {
                    Some(t) if (0.0..=1.0).contains(&t) => Some(t),
                    _ => {
                        return Err(bad(
                            "properties.turn_share",
                            "must be a number between 0 and 1",
                        ));
                    }
                },
            };
            let uphill_first = match props.get("uphill_first") {
                None | Some(Value::Null) => false,
                Some(v) => v
                    .as_bool()
                    .ok_or_else(|| bad("properties.uphill_first", "must be true or false"))?,
            };
            crossings.push(Crossing {
                feature: i,
                line: c,
                priority,
                turn_share,
                uphill_first,
            });
            continue;
        }
        let kind = RegionKind::from_name(kind).ok_or_else(|| {
            let names: Vec<_> = RegionKind::ALL.iter().map(|k| k.name()).collect();
            bad(
                "properties.kind",
                &format!(
                    "{kind:?} is not road_centreline, crossing_centreline, machine or a region kind ({})",
                    names.join(", ")
                ),
            )
        })?;
        let id = props
            .get("id")
            .and_then(Value::as_str)
            .ok_or_else(|| bad("properties.id", "is missing or not a string"))?
            .to_string();
        if regions.iter().any(|r| r.id == id) {
            return Err(bad(
                "properties.id",
                &format!("{id:?} repeats an earlier region's id"),
            ));
        }
        let polygons: Vec<&Value> = match gtype {
            "Polygon" => vec![coords],
            "MultiPolygon" => coords
                .as_array()
                .map(|a| a.iter().collect())
                .ok_or_else(|| bad("geometry.coordinates", "must be an array of polygons"))?,
            other => {
                return Err(bad(
                    "geometry.type",
                    &format!("is {other:?}; a region is a Polygon or MultiPolygon"),
                ));
            }
        };
        let mut rings = Vec::new();
        for poly in polygons {
            let list = poly
                .as_array()
                .ok_or_else(|| bad("geometry.coordinates", "must be an array of rings"))?;
            for ring in list {
                let mut pts: Vec<[f64; 2]> = positions(ring)
                    .ok_or_else(|| bad("geometry.coordinates", "must hold [x, y] positions"))?
                    .into_iter()
                    .map(|p| [p[0], p[1]])
                    .collect();
                if pts.len() >= 2 && pts.first() == pts.last() {
                    pts.pop();
                }
                if pts.len() < 3 {
                    return Err(bad(
                        "geometry.coordinates",
                        "has a ring of fewer than three points",
                    ));
                }
                rings.push(pts);
            }
        }
        match props.get("condition") {
            None | Some(Value::Null) => {}
            Some(v) => {
                let c = v
                    .as_str()
                    .and_then(|c| RoadCondition::deserialize(serde_json::Value::from(c)).ok())
                    .ok_or_else(|| {
                        bad(
                            "properties.condition",
                            &format!("is {v}; it is one of \"dry\", \"wet\", \"muddy\" or \"loose-gravel\""),
                        )
                    })?;
                if !kind.traversable() {
                    return Err(bad(
                        "properties.condition",
                        &format!("is for drivable regions; a {} is not one", kind.name()),
                    ));
                }
                conditions.push((id.clone(), c));
            }
        }
        regions.push(Region {
            id,
            kind,
            rings,
            speed_limit_kmh: number("speed_limit_kmh")?,
        });
    }
    let centreline = centreline.ok_or_else(|| {
        fail(
            path,
            "has no LineString feature of kind road_centreline; the route follows one",
        )
    })?;
    Ok(RegionsFile {
        regions,
        centreline,
        crossings,
        crs: geo_crs(&geo),
        conditions,
        machines,
    })
}

/// `[[x, y(, z)], ...]` as `[x, y, z]` (z NaN where absent).
fn positions(v: &Value) -> Option<Vec<[f64; 3]>> {
    v.as_array()?.iter().map(position).collect()
}

/// `[x, y(, z)]` as `[x, y, z]` (z NaN where absent).
fn position(p: &Value) -> Option<[f64; 3]> {
    let a = p.as_array()?;
    let x = a.first()?.as_f64()?;
    let y = a.get(1)?.as_f64()?;
    let z = a.get(2).and_then(Value::as_f64).unwrap_or(f64::NAN);
    (x.is_finite() && y.is_finite()).then_some([x, y, z])
}

/// The world of a map: the DEM's heights, surfaces from the regions (road
/// where a truck may drive, berm on berms, rock elsewhere), the route along
/// the centreline at its own heights (the DEM's where a vertex has none)
/// with each point's limit from the region it is in, and the two lanes on
/// the map's traffic side; where the map has a crossing road, the junction
/// with its lanes and turns (built as a generated one is, for a road in
/// `condition`). Refuses a crossing road that is not straight, does not meet
/// the road once at 60 to 120 degrees [`CROSSING_END_MIN_M`] or more from
/// its ends, or whose
/// turns do not fit, naming its feature.
pub fn world_of(map: &Map, condition: RoadCondition) -> Result<World, MapError> {
    world_for_route(map, condition, false)
}

/// [`world_of`], with the junction's turns built where the ego's route
/// turns there (`ego_turns`) even if no machine does. The ego's route is
/// the forward lane; [`crate::world::generate`] sets the scenario's.
pub(crate) fn world_for_route(
    map: &Map,
    condition: RoadCondition,
    ego_turns: bool,
) -> Result<World, MapError> {
    let mut terrain = map.terrain.clone();
    let n = terrain.n;
    if !map.conditions.is_empty() {
        terrain.condition = vec![None; n * n];
    }
    for iy in 0..n {
        for ix in 0..n {
            let (x, y) = (
                terrain.x0 + ix as f64 * terrain.res,
                terrain.y0 + iy as f64 * terrain.res,
            );
            let region = map.regions.at(x, y);
            terrain.surface[iy * n + ix] = match region {
                Some(r) if r.kind.traversable() => Surface::Road,
                Some(r) if r.kind == RegionKind::Berm => Surface::Berm,
                _ => Surface::Rock,
            };
            // The deciding region's own condition, where it has one.
            let own = region.and_then(|r| map.conditions.iter().find(|(id, _)| *id == r.id));
            if let Some((_, c)) = own {
                terrain.condition[iy * n + ix] = Some(*c);
            }
        }
    }
    let c = &map.centreline;
    let mut raw: Vec<RoutePoint> = Vec::with_capacity(c.points.len());
    let mut s = 0.0;
    for (i, p) in c.points.iter().enumerate() {
        if i > 0 {
            let q = c.points[i - 1];
            s += (p[0] - q[0]).hypot(p[1] - q[1]);
        }
        raw.push(RoutePoint {
            x: p[0],
            y: p[1],
            z: vertex_z(p, &terrain),
            s,
            heading: 0.0,
            speed_limit: 0.0,
            half_width: c.half_widths_m.as_ref().map_or(c.half_width_m, |w| w[i]),
        });
    }
    let mut points = resample(&raw);
    // Central differences: within a hair of the curve's own heading.
    let last = points.len() - 1;
    let headings: Vec<f64> = (0..=last)
        .map(|i| {
            let (a, b) = (points[i.saturating_sub(1)], points[(i + 1).min(last)]);
            (b.y - a.y).atan2(b.x - a.x)
        })
        .collect();
    for (p, h) in points.iter_mut().zip(headings) {
        p.heading = h;
        let kmh = limit_kmh(&map.regions, p.x, p.y, c.speed_limit_kmh);
        p.speed_limit = kmh / 3.6;
    }
    let road = Route { points };
    let side = map.manifest.traffic_side;
    let mut lanes: Vec<Lane> = lanes_of(&road, side).to_vec();
    let junctions = map_junctions(map, &road, &terrain, condition, ego_turns, &mut lanes)?;
    let (ego_route, ego_legs) =
        crate::world::ego_route(&lanes, crate::scenario::RouteTurn::Straight, &[])
            .map_err(|m| fail(&map.regions_file, m))?;
    Ok(World {
        ego_route,
        ego_legs,
        terrain,
        road,
        lanes,
        junctions,
        region_conditions: map.conditions.clone(),
        regions: map.regions.clone(),
        fixtures: map.machines.clone(),
        bays: Vec::new(),
        bay_error: None,
        loader: None,
        pit: None,
        origin_m: map.origin_m,
        epsg: map.epsg,
    })
}

/// A map's junctions, one per crossing road, built on `road` (whose lanes
/// `lanes` holds; each junction's are added) in the order the route
/// reaches them, so a route that turns turns at the first. Refuses,
/// naming the later feature, junctions closer than
/// [`JUNCTION_SPACING_M`] along the road, two with one id, and crossing
/// roads that meet each other or run through another's box.
fn map_junctions(
    map: &Map,
    road: &Route,
    terrain: &Terrain,
    condition: RoadCondition,
    ego_turns: bool,
    lanes: &mut Vec<Lane>,
) -> Result<Vec<crate::junction::Junction>, MapError> {
    let at_feature = |c: &Crossing, m: String| {
        fail(
            &map.regions_file,
            format!("features[{}] (crossing_centreline): {m}", c.feature),
        )
    };
    // Turns start where a truck can brake on the slipperiest region.
    let condition = RoadCondition::slipperiest(
        std::iter::once(condition).chain(map.conditions.iter().map(|(_, c)| *c)),
    );
    let mut plans = Vec::with_capacity(map.crossings.len());
    for c in &map.crossings {
        let mut plan =
            crossing_plan(map, c, road, terrain, condition).map_err(|m| at_feature(c, m))?;
        plan.ego_turns = ego_turns;
        plans.push((c, plan));
    }
    plans.sort_by(|a, b| a.1.at.s.total_cmp(&b.1.at.s));
    // A junction without an intersection region of its own is numbered
    // along the road (`junction-1`, ...), past the regions' names.
    let named: Vec<String> = plans.iter().map(|p| p.1.id.clone()).collect();
    let mut next = 1;
    for (_, plan) in plans.iter_mut().filter(|p| p.1.id.is_empty()) {
        while named.contains(&format!("junction-{next}")) {
            next += 1;
        }
        plan.id = format!("junction-{next}");
        next += 1;
    }
    for k in 1..plans.len() {
        let (later, earlier) = (&plans[k], &plans[k - 1]);
        let gap = later.1.at.s - earlier.1.at.s;
        if gap < crate::junction::JUNCTION_SPACING_M {
            return Err(at_feature(
                later.0,
                format!(
                    "meets the road_centreline {gap:.0} m from the junction of features[{}]; junctions lie {} m or more apart along the road",
                    earlier.0.feature,
                    crate::junction::JUNCTION_SPACING_M
                ),
            ));
        }
        for other in &plans[..k] {
            if other.1.id == later.1.id {
                return Err(at_feature(
                    later.0,
                    format!(
                        "its junction's intersection region {:?} is the junction of features[{}] too: each junction has its own",
                        later.1.id, other.0.feature
                    ),
                ));
            }
            if crate::junction::segments_meet(&later.1.crossing, &other.1.crossing) {
                return Err(at_feature(
                    later.0,
                    format!(
                        "meets the crossing road of features[{}]; crossing roads meet only the road_centreline, each at its own junction",
                        other.0.feature
                    ),
                ));
            }
        }
    }
    let mut junctions: Vec<crate::junction::Junction> = Vec::with_capacity(plans.len());
    // Each junction's own lanes (its crossing road's and its turns).
    let mut own: Vec<std::ops::Range<usize>> = Vec::with_capacity(plans.len());
    let mut features = Vec::with_capacity(plans.len());
    for (c, plan) in plans {
        let first = lanes.len();
        let junction = crate::world::add_junction(lanes, road, map.manifest.traffic_side, plan)
            .map_err(|m| at_feature(c, m))?;
        own.push(first..lanes.len());
        junctions.push(junction);
        features.push(c);
    }
    for (j, junction) in junctions.iter().enumerate() {
        for (k, range) in own.iter().enumerate() {
            if k == j {
                continue;
            }
            if let Some(l) = range
                .clone()
                .find(|&l| junction.crossing_of(&lanes[l].path).is_some())
            {
                return Err(at_feature(
                    features[j.max(k)],
                    format!(
                        "the lane {} of the junction of features[{}] runs through the box of the junction of features[{}]; junctions lie apart, each crossing road meeting only the road_centreline",
                        lanes[l].id, features[k].feature, features[j].feature
                    ),
                ));
            }
        }
    }
    Ok(junctions)
}

/// A centreline vertex's height: its own, or the DEM's where it has none.
fn vertex_z(p: &[f64; 3], terrain: &Terrain) -> f64 {
    if p[2].is_finite() {
        p[2]
    } else {
        terrain.height_at(p[0], p[1])
    }
}

/// The speed limit at `(x, y)` (km/h): the region's deciding there, or
/// the centreline's `default` where it sets none.
fn limit_kmh(regions: &Regions, x: f64, y: f64, default: f64) -> f64 {
    regions
        .at(x, y)
        .and_then(|r| r.speed_limit_kmh)
        .unwrap_or(default)
}

/// How far a crossing road's vertices may lie off the straight line from
/// its first to its last (m).
pub const CROSSING_STRAIGHT_M: f64 = 0.5;

/// The shortest arm of a crossing road (m past the road's centreline), as
/// on a generated one.
pub const CROSSING_ARM_MIN_M: f64 = 100.0;

/// The least distance of a map's junction from its road's ends (m).
pub const CROSSING_END_MIN_M: f64 = 50.0;

/// What a map's junction names when it does not fit.
const MAP_NAMING: crate::world::JunctionNaming = crate::world::JunctionNaming {
    road_room: "road_centreline",
    arm_room: "crossing_centreline",
    room_hint: "the crossing road must meet the road farther from the road's ends, or its arm be longer",
    fit: "crossing_centreline",
    fit_hint: "widen the roads (half_width_m) or have them meet nearer a right angle",
};

/// The junction of a map's crossing road `c` on its route's `road`: where
/// the straight crossing meets the road's centreline, its arms (a part of
/// it that ends on the road's carriageway is no arm, so a line drawn to
/// the road or a little across it is a T-junction) and its points every
/// metre at the file's heights (the DEM's where a vertex has none), each
/// with the limit of the region it is in.
fn crossing_plan(
    map: &Map,
    c: &Crossing,
    road: &Route,
    terrain: &Terrain,
    condition: RoadCondition,
) -> Result<crate::world::JunctionPlan, String> {
    let pts = &c.line.points;
    let (a, b) = (pts[0], pts[pts.len() - 1]);
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
    // Each vertex's distance along the line, and its height.
    let mut along: Vec<(f64, f64)> = Vec::with_capacity(pts.len());
    for (k, p) in pts.iter().enumerate() {
        let (ex, ey) = (p[0] - a[0], p[1] - a[1]);
        let off = (ey * u[0] - ex * u[1]).abs();
        if off > CROSSING_STRAIGHT_M {
            return Err(format!(
                "vertex {k} lies {off:.1} m off the straight line from its first position to its last; a crossing road is straight (within {CROSSING_STRAIGHT_M} m)"
            ));
        }
        along.push((ex * u[0] + ey * u[1], vertex_z(p, terrain)));
    }
    if along.windows(2).any(|w| w[1].0 < w[0].0) {
        return Err("turns back on itself: its vertices run from one end to the other".into());
    }
    // Where it meets the road's centreline: (along the crossing, along the
    // road). It may stop on the carriageway short of the centreline.
    let mut meets: Vec<(f64, f64)> = Vec::new();
    for w in road.points.windows(2) {
        let (p, q) = (w[0], w[1]);
        let d = [q.x - p.x, q.y - p.y];
        let den = u[0] * d[1] - u[1] * d[0];
        if den.abs() < 1e-12 {
            continue;
        }
        let e = [p.x - a[0], p.y - a[1]];
        let t = (e[0] * d[1] - e[1] * d[0]) / den;
        let r = (e[0] * u[1] - e[1] * u[0]) / den;
        let reach = p.half_width;
        if (0.0..=1.0).contains(&r) && (-reach..=len + reach).contains(&t) {
            let s = p.s + r * (q.s - p.s);
            if meets.last().is_none_or(|m| (s - m.1).abs() > 0.5) {
                meets.push((t, s));
            }
        }
    }
    let (t, s) = match meets[..] {
        [] => {
            return Err(
                "does not meet the road_centreline: a crossing road crosses it, or ends on its carriageway"
                    .into(),
            );
        }
        [m] => m,
        _ => {
            return Err(format!(
                "meets the road_centreline {} times; a map has one junction, where its crossing road meets the road once",
                meets.len()
            ));
        }
    };
    // To the millimetre of the file's coordinates: a road point takes its
    // heading from the vertex it follows, so a crossing drawn through a
    // vertex takes that vertex's.
    let s = (s * 1000.0).round() / 1000.0;
    let total = road.length();
    // A generated junction lies 80 m from its road's ends, and the route
    // exported as the centreline is cut short by pads' stand-offs (up to
    // 20 m): 50 m leaves room for both (and the turns' leads are checked
    // where they are built).
    if !(CROSSING_END_MIN_M..=total - CROSSING_END_MIN_M).contains(&s) {
        return Err(format!(
            "meets the road_centreline at s = {s:.0} m; a junction lies {CROSSING_END_MIN_M} m or more from the road's ends ({CROSSING_END_MIN_M} to {:.0} m)",
            total - CROSSING_END_MIN_M
        ));
    }
    // Its heading and width between its vertices' (`Route::at` keeps the
    // one before), so the box does not change with where the road's
    // vertices happen to lie.
    let mut at = road.at(s);
    let next = road.at(s + crate::world::ROUTE_SPACING_M);
    let f = (s / crate::world::ROUTE_SPACING_M).fract();
    at.heading += f * crate::pit::wrap(next.heading - at.heading);
    at.half_width += f * (next.half_width - at.half_width);
    let heading = u[1].atan2(u[0]);
    let sin = (heading - at.heading).sin().abs();
    // A hundredth of a degree for the millimetres a map's positions are
    // rounded to.
    if sin < (60f64 - 0.01).to_radians().sin() {
        return Err(format!(
            "meets the road_centreline at {:.0} degrees; 60 to 120 are supported",
            sin.asin().to_degrees()
        ));
    }
    // A part of the line that ends on the road's carriageway (within its
    // half width and 20 m past the centreline) is no arm.
    let on_road_m = at.half_width + 20.0;
    let arm = |l: f64| if l > on_road_m { l } else { 0.0 };
    let (back, ahead) = (arm(t), arm(len - t));
    for l in [back, ahead] {
        if l > 0.0 && l < CROSSING_ARM_MIN_M - 0.01 {
            return Err(format!(
                "has an arm of {l:.0} m past the road_centreline; an arm runs {CROSSING_ARM_MIN_M} m or more (a line that ends within {on_road_m:.0} m of the centreline ends on the road: a T-junction)"
            ));
        }
    }
    if back == 0.0 && ahead == 0.0 {
        return Err(format!(
            "has no arm: it reaches no more than {on_road_m:.0} m past the road_centreline either way"
        ));
    }
    let z_at = |d: f64| {
        let k = along
            .partition_point(|v| v.0 <= d)
            .clamp(1, along.len() - 1);
        let ((d0, z0), (d1, z1)) = (along[k - 1], along[k]);
        if d1 > d0 {
            z0 + (z1 - z0) * ((d - d0) / (d1 - d0)).clamp(0.0, 1.0)
        } else {
            z1
        }
    };
    // Every metre from its first vertex (where that starts an arm).
    let (first, n) = (t - back, (back + ahead).round() as usize);
    let points = (0..=n)
        .map(|i| {
            let d = first + i as f64;
            let (x, y) = (a[0] + d * u[0], a[1] + d * u[1]);
            let kmh = limit_kmh(&map.regions, x, y, c.line.speed_limit_kmh);
            RoutePoint {
                x,
                y,
                z: z_at(d),
                s: i as f64,
                heading,
                speed_limit: kmh / 3.6,
                half_width: c.line.half_width_m,
            }
        })
        .collect();
    let tee = back == 0.0 || ahead == 0.0;
    let id = map
        .regions
        .at(at.x, at.y)
        .filter(|r| r.kind == RegionKind::Intersection)
        .map_or_else(String::new, |r| r.id.clone());
    Ok(crate::world::JunctionPlan {
        id,
        at,
        crossing: Route { points },
        tee,
        turn_share: c
            .turn_share
            .unwrap_or(crate::scenario::default_turn_share(tee)),
        priority_road: c.priority.road(),
        condition,
        naming: MAP_NAMING,
        ego_turns: false,
        uphill_first: c.uphill_first,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mineloop-map-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    /// The default scenario's world under seed 11, written as a map with
    /// `format` into a fresh `tmp(name)`: the world, the directory and the
    /// manifest.
    fn written(name: &str, format: DemFormat) -> (World, PathBuf, PathBuf) {
        written_from("haul-road-short", 11, name, format)
    }

    /// [`written`] for the world of a built-in scenario under `seed`.
    fn written_from(
        scenario: &str,
        seed: u64,
        name: &str,
        format: DemFormat,
    ) -> (World, PathBuf, PathBuf) {
        let scn = Scenario::load(scenario).expect("builtin");
        let generated = crate::world::generate(&scn, seed).expect("world");
        let dir = tmp(name);
        let manifest =
            write(&generated, "t", TrafficSide::Right, 1.8, &dir, format).expect("write");
        (generated, dir, manifest)
    }

    /// The same regions in both worlds: ids, kinds and limits, vertices to
    /// the millimetre.
    fn same_regions(a: &World, b: &World) {
        let (a, b) = (a.regions.all(), b.regions.all());
        assert_eq!(a.len(), b.len());
        for (ra, rb) in a.iter().zip(b) {
            assert_eq!(
                (&ra.id, ra.kind, ra.speed_limit_kmh),
                (&rb.id, rb.kind, rb.speed_limit_kmh)
            );
            for (pa, pb) in ra.rings.iter().flatten().zip(rb.rings.iter().flatten()) {
                assert!((pa[0] - pb[0]).abs() <= 5e-4 && (pa[1] - pb[1]).abs() <= 5e-4);
            }
        }
    }

    /// The same bytes in `files` of both directories.
    fn same_files(a: &Path, b: &Path, files: &[&str]) {
        for f in files {
            let (x, y) = (std::fs::read(a.join(f)), std::fs::read(b.join(f)));
            assert!(x.expect("first") == y.expect("second"), "{f} differs");
        }
    }

    #[test]
    fn a_generated_mine_written_and_read_back_is_the_same_mine() {
        round_trip("haul-road-short", 11, "roundtrip");
    }

    /// Takes every feature of `kind` out of the regions file at `path`.
    fn drop_features(path: &Path, kind: &str) {
        let text = std::fs::read_to_string(path).expect("geojson");
        let mut v: Value = serde_json::from_str(&text).expect("json");
        v["features"]
            .as_array_mut()
            .expect("features")
            .retain(|f| f["properties"]["kind"] != kind);
        std::fs::write(path, v.to_string()).expect("edit");
    }

    /// A load-haul-dump cycle exported as a map runs its bays on the map's
    /// pads: the exported scenario keeps both areas, the map holds the face
    /// shovel, and the bays are the generated ones, for a shovel and for a
    /// wheel loader. Without the shovel on the map, or with one area alone,
    /// it is refused naming the area.
    #[test]
    fn a_haul_cycle_exported_as_a_map_runs_the_same_bays() {
        for name in ["haul-cycle", "haul-cycle-wheel-loader"] {
            let scn = Scenario::load(name).expect("builtin");
            let dir = tmp(&format!("cycle-{name}"));
            let path = export(&scn, 5, &dir, DemFormat::Png).expect("export");
            let on_map = Scenario::from_file(&path).expect("the exported scenario loads");
            assert!(on_map.loading_area.is_some() && on_map.dumping_area.is_some());
            let generated = crate::world::generate(&scn, 5).expect("world");
            let driven = crate::world::generate(&on_map, 5).expect("map world");
            assert_eq!(generated.bays.len(), 2, "{name}: {:?}", generated.bay_error);
            assert_eq!(driven.bays.len(), 2, "{name}");
            for (a, b) in generated.bays.iter().zip(&driven.bays) {
                assert_eq!(a.kind, b.kind);
                assert_eq!((a.from_lane, a.to_lane), (b.from_lane, b.to_lane));
                assert!((a.branch_s - b.branch_s).abs() < 0.05, "{name}: branch");
                assert!((a.merge_s - b.merge_s).abs() < 0.05, "{name}: merge");
                for (la, lb) in a.legs.iter().zip(&b.legs) {
                    assert_eq!((la.id, la.reverse), (lb.id, lb.reverse));
                    let worst = la
                        .path
                        .points
                        .iter()
                        .zip(&lb.path.points)
                        .map(|(p, q)| (p.x - q.x).hypot(p.y - q.y))
                        .fold(0.0, f64::max);
                    assert!(
                        worst < 0.05 && la.path.points.len() == lb.path.points.len(),
                        "{name} {}: {worst} m",
                        la.id
                    );
                }
            }
            assert_eq!(
                generated.loader.is_some(),
                driven.loader.is_some(),
                "{name}"
            );
            let kinds = |w: &World| w.fixtures.iter().map(|f| f.kind).collect::<Vec<_>>();
            assert_eq!(kinds(&generated), kinds(&driven), "{name}");
            if name == "haul-cycle" {
                // A truck parked on the map stays parked there.
                let geo_path = dir.join("regions.geojson");
                let text = std::fs::read_to_string(&geo_path).expect("geojson");
                let mut v: Value = serde_json::from_str(&text).expect("json");
                let p = driven.road.points[driven.road.points.len() / 2];
                let [x, y] = p.beside(-(p.half_width + 30.0));
                v["features"].as_array_mut().expect("features").push(json!({
                    "type": "Feature",
                    "properties": {"kind": "machine", "machine": "haul-truck", "heading_deg": 0.0},
                    "geometry": {"type": "Point", "coordinates": [x, y]},
                }));
                std::fs::write(&geo_path, v.to_string()).expect("edit");
                let parked = crate::world::generate(&on_map, 5).expect("map world");
                assert_eq!(parked.bays.len(), 2);
                assert!(
                    parked
                        .fixtures
                        .iter()
                        .any(|f| f.kind == crate::traffic::MachineKind::HaulTruck),
                    "the parked truck is kept"
                );
                // The map without its shovel cannot load.
                drop_features(&dir.join("regions.geojson"), "machine");
                let e = crate::world::generate(&on_map, 5).expect_err("no shovel");
                assert!(
                    e.to_string()
                        .contains("loading_area: the map has no excavator"),
                    "{e}"
                );
                let mut alone = on_map.clone();
                alone.dumping_area = None;
                let e = Scenario::parse(&alone.to_toml(), "t.toml").expect_err("alone");
                assert!(
                    e.to_string()
                        .contains("`loading_area` on a map comes with the other area"),
                    "{e}"
                );
            }
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    /// The cycle's trucks take no turns yet: a map whose crossing road's
    /// traffic turns (a T) cannot run the cycle's bays.
    #[test]
    fn the_haul_cycle_on_a_map_with_a_turning_junction_is_refused() {
        let scn = Scenario::load("haul-road-t-junction").expect("builtin");
        let dir = tmp("cycle-tee");
        let path = export(&scn, scn.seed, &dir, DemFormat::Png).expect("export");
        let mut on_map = Scenario::from_file(&path).expect("scenario");
        on_map.loading_area = Some(crate::scenario::AreaSpec::default());
        on_map.dumping_area = Some(crate::scenario::AreaSpec::default());
        let e = crate::world::generate(&on_map, scn.seed).expect_err("turning traffic");
        assert!(e.to_string().contains("take no junction's turns"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The open pit: its benched walls, the spiral ramp's regions and
    /// limits, and the pads come back; and its exported scenario (no
    /// `[pit]`: the map brings it) drives the same route.
    #[test]
    fn a_pit_written_and_read_back_is_the_same_pit() {
        let imported = round_trip("open-pit", 3, "roundtrip-pit");
        // The face shovel at the loading pad.
        let machines: Vec<_> = imported.fixtures.iter().map(|f| f.kind).collect();
        assert_eq!(machines, [crate::traffic::MachineKind::Excavator]);
        let kinds: Vec<RegionKind> = imported.regions.all().iter().map(|r| r.kind).collect();
        for k in [
            RegionKind::PitWall,
            RegionKind::Ramp,
            RegionKind::Loading,
            RegionKind::Dumping,
        ] {
            assert!(kinds.contains(&k), "{k:?} in {kinds:?}");
        }
        let scn = Scenario::load("open-pit").expect("builtin");
        let dir = tmp("pit-scenario");
        let path = export(&scn, 3, &dir, DemFormat::Png).expect("export");
        let on_map = Scenario::from_file(&path).expect("the exported pit scenario loads");
        assert!(on_map.pit.is_none() && on_map.map.is_some());
        let generated = crate::world::generate(&scn, 3).expect("world");
        let driven = crate::world::generate(&on_map, 3).expect("map world");
        let (a, b) = (generated.route(), driven.route());
        assert!(
            (a.length() - b.length()).abs() < 0.05,
            "{} vs {}",
            a.length(),
            b.length()
        );
        // The ramp's limit holds on the same stretch.
        for (p, q) in a.points.iter().zip(&b.points).step_by(10) {
            assert!(
                (p.speed_limit - q.speed_limit).abs() < 1e-9,
                "limit at s={}",
                p.s
            );
            assert!((p.z - q.z).abs() < 0.01, "height at s={}", p.s);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Writes the world of `scenario` under `seed` as a map, reads it back
    /// and checks that it is the same mine; returns the world read.
    fn round_trip(scenario: &str, seed: u64, name: &str) -> World {
        let (generated, dir, manifest) = written_from(scenario, seed, name, DemFormat::Png);
        let map = read(&manifest).expect("read");
        let imported = world_of(&map, RoadCondition::Dry).expect("world");

        same_regions(&generated, &imported);
        // The machines that stand (a face shovel, a parked truck) come
        // back in place, facing the same way.
        assert_eq!(generated.fixtures.len(), imported.fixtures.len());
        for (a, b) in generated.fixtures.iter().zip(&imported.fixtures) {
            assert_eq!(a.kind, b.kind);
            let d = (0..3)
                .map(|k| (a.base[k] - b.base[k]).abs())
                .fold(0.0, f64::max);
            assert!(d < 2e-3, "{a:?} vs {b:?}");
            assert!((a.heading - b.heading).abs() < 1e-6, "{a:?} vs {b:?}");
        }
        assert!(
            generated
                .regions
                .all()
                .iter()
                .any(|r| r.kind == RegionKind::Ramp)
        );
        // Heights to the centimetre step of the DEM.
        let t = &generated.terrain;
        assert_eq!(
            (t.n, t.res, t.x0, t.y0),
            (
                imported.terrain.n,
                imported.terrain.res,
                imported.terrain.x0,
                imported.terrain.y0
            )
        );
        let worst = t
            .heights
            .iter()
            .zip(&imported.terrain.heights)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= 0.0051, "height error {worst} m");
        // The lookup agrees at every terrain node.
        let mut differ = 0;
        for iy in 0..t.n {
            for ix in 0..t.n {
                let (x, y) = (t.x0 + ix as f64 * t.res, t.y0 + iy as f64 * t.res);
                let ka = generated.regions.at(x, y).map(|r| &r.id);
                let kb = imported.regions.at(x, y).map(|r| &r.id);
                differ += usize::from(ka != kb);
            }
        }
        assert!(
            differ <= t.n * t.n / 10_000,
            "{differ} nodes in other regions"
        );
        // Route and lanes: positions to a centimetre, limits exactly.
        let (ra, rb) = (&generated.route().points, &imported.route().points);
        assert!((ra.len() as i64 - rb.len() as i64).abs() <= 1);
        for (p, q) in ra.iter().zip(rb.iter()) {
            assert!(
                (p.x - q.x).hypot(p.y - q.y) < 0.02,
                "at s={}: {p:?} vs {q:?}",
                p.s
            );
            assert!((p.z - q.z).abs() < 0.01);
            // A lane point takes the limit of a road point within a metre
            // of it, and a road point on a region's edge (a pad's end) may
            // fall either side of it after the millimetre rounding.
            let (c, sn) = (p.heading.cos(), p.heading.sin());
            let id = |x: f64, y: f64| generated.regions.at(x, y).map(|r| r.id.clone());
            let on_edge = id(p.x - c, p.y - sn) != id(p.x + c, p.y + sn);
            assert!(
                on_edge || (p.speed_limit - q.speed_limit).abs() < 1e-9,
                "limit at s={}: {} vs {} m/s",
                p.s,
                p.speed_limit,
                q.speed_limit,
            );
            // The width, widened on the curves, to the millimetre.
            assert!(
                (p.half_width - q.half_width).abs() < 1e-3,
                "half width at s={}: {} vs {}",
                p.s,
                p.half_width,
                q.half_width
            );
        }
        let widths = |w: &World| {
            w.road
                .points
                .iter()
                .map(|p| p.half_width)
                .fold(0.0, f64::max)
        };
        assert!(widths(&imported) > widths(&generated) - 1e-3 && widths(&imported) > 15.0);
        for (p, q) in generated.road.points.iter().zip(&imported.road.points) {
            let dh = (p.heading - q.heading).rem_euclid(std::f64::consts::TAU);
            assert!(
                dh.min(std::f64::consts::TAU - dh) < 0.005,
                "heading at s={}",
                p.s
            );
        }
        // Writing what was read gives the same DEM, manifest and regions
        // (the centreline is the resampled route, within a millimetre).
        let again = tmp(&format!("{name}-again"));
        write(
            &imported,
            "t",
            TrafficSide::Right,
            1.8,
            &again,
            DemFormat::Png,
        )
        .expect("write again");
        same_files(&dir, &again, &["dem.png", "map.toml"]);
        let features = |d: &Path| -> Vec<Value> {
            let text = std::fs::read_to_string(d.join("regions.geojson")).expect("geojson");
            let v: Value = serde_json::from_str(&text).expect("json");
            let mut f = v["features"].as_array().expect("features").clone();
            f.retain(|f| f["properties"]["kind"] != "road_centreline");
            f
        };
        assert!(features(&dir) == features(&again), "the regions differ");
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&again);
        imported
    }

    /// The default mine written as a survey in UTM zone 50 S (EPSG:32750),
    /// 500 km east and 7000 km north, with a GeoTIFF DEM: the world, the
    /// directory and the manifest.
    fn written_far(name: &str) -> (World, PathBuf, PathBuf) {
        let scn = Scenario::load("haul-road-short").expect("builtin");
        let generated = crate::world::generate(&scn, 11).expect("world");
        let mut far = generated.clone();
        far.origin_m = [500_000.0, 7_000_000.0];
        far.epsg = Some(32750);
        let dir = tmp(name);
        let manifest = write(
            &far,
            "utm",
            TrafficSide::Right,
            1.8,
            &dir,
            DemFormat::GeoTiff,
        )
        .expect("write");
        (generated, dir, manifest)
    }

    /// Where a map's coordinates are large (a UTM survey), the simulator
    /// works about a whole-kilometre origin near the DEM's centre, so that
    /// its `f32` sensors and physics keep millimetres: the same mine as the
    /// one written at the origin, and written back where it lies.
    #[test]
    fn a_survey_far_out_in_utm_is_simulated_about_a_local_origin_and_written_back_where_it_lies() {
        assert_eq!(local_origin([120.0, -9_999.0]), [0.0, 0.0]);
        assert_eq!(
            local_origin([499_650.4, 7_000_499.0]),
            [500_000.0, 7_000_000.0]
        );
        let (generated, dir, manifest) = written_far("utm");
        let text = std::fs::read_to_string(dir.join("regions.geojson")).expect("geojson");
        let geo: Value = serde_json::from_str(&text).expect("json");
        assert_eq!(
            geo["crs"]["properties"]["name"],
            "urn:ogc:def:crs:EPSG::32750"
        );
        let first = &geo["features"][0]["geometry"]["coordinates"][0][0];
        let (x, y) = (first[0].as_f64().expect("x"), first[1].as_f64().expect("y"));
        assert!(
            x > 499_000.0 && y > 6_999_000.0,
            "the files hold the survey's ({x}, {y})"
        );

        let map = read(&manifest).expect("read");
        assert_eq!(
            (map.origin_m, map.epsg),
            ([500_000.0, 7_000_000.0], Some(32750))
        );
        let t = &map.terrain;
        assert!(
            (t.x0 - generated.terrain.x0).abs() < 1e-6
                && (t.y0 - generated.terrain.y0).abs() < 1e-6,
            "local placement ({}, {})",
            t.x0,
            t.y0
        );
        let imported = world_of(&map, RoadCondition::Dry).expect("world");
        for (p, q) in generated
            .route()
            .points
            .iter()
            .zip(&imported.route().points)
        {
            assert!(
                (p.x - q.x).hypot(p.y - q.y) < 0.02,
                "at s={}: {p:?} vs {q:?}",
                p.s
            );
        }
        same_regions(&generated, &imported);
        // Written again from the local world: the same DEM and manifest,
        // in the survey's coordinates and CRS.
        let again = tmp("utm-again");
        write(
            &imported,
            "utm",
            TrafficSide::Right,
            1.8,
            &again,
            DemFormat::GeoTiff,
        )
        .expect("write again");
        same_files(&dir, &again, &["dem.tif", "map.toml"]);
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&again);
    }

    /// GDAL writes a `crs` member into GeoJSON: regions saved in another
    /// CRS than the DEM's, or in longitude and latitude, are refused with
    /// the `ogr2ogr` call that fixes them; so is a centreline that looks
    /// like degrees where the file says nothing.
    #[test]
    fn regions_in_another_crs_or_in_degrees_are_refused_naming_the_fix() {
        let (_, dir, manifest) = written_far("utm-crs");
        let path = dir.join("regions.geojson");
        let text = std::fs::read_to_string(&path).expect("geojson");
        let mut geo: Value = serde_json::from_str(&text).expect("json");
        let mut with_crs = |name: &str| {
            geo["crs"] = json!({"type": "name", "properties": {"name": name}});
            std::fs::write(&path, geo.to_string()).expect("write");
            read(&manifest).err().map(|e| e.to_string())
        };
        assert!(
            with_crs("urn:ogc:def:crs:EPSG::32750").is_none(),
            "the DEM's own CRS reads"
        );
        let e = with_crs("urn:ogc:def:crs:EPSG::32751").expect("refused");
        assert!(
            e.contains("regions.geojson")
                && e.contains("EPSG:32751 and the DEM in EPSG:32750")
                && e.contains("ogr2ogr -t_srs EPSG:32750"),
            "{e}"
        );
        let e = with_crs("urn:ogc:def:crs:OGC:1.3:CRS84").expect("refused");
        assert!(
            e.contains("longitude and latitude (crs urn:ogc:def:crs:OGC:1.3:CRS84)"),
            "{e}"
        );
        let e = with_crs("EPSG:4326").expect("refused");
        assert!(e.contains("longitude and latitude"), "{e}");
        // No crs, but a centreline in degrees: too short for a road in
        // metres, or (spanning degrees) off the DEM.
        let in_degrees = |coords: Value| {
            let mut geo: Value = serde_json::from_str(&text).expect("json");
            let line = geo["features"]
                .as_array_mut()
                .and_then(|f| f.last_mut())
                .expect("centreline");
            line["geometry"]["coordinates"] = coords;
            if let Some(p) = line["properties"].as_object_mut() {
                p.remove("half_widths_m");
            }
            std::fs::write(&path, geo.to_string()).expect("write");
            match read(&manifest) {
                Ok(_) => panic!("a centreline in degrees is refused"),
                Err(e) => e.to_string(),
            }
        };
        let e = in_degrees(json!([[117.1, -31.9, 10.0], [117.2, -31.9, 10.0]]));
        assert!(
            e.contains("shorter than 20 m (its positions look like longitude and latitude"),
            "{e}"
        );
        let e = in_degrees(json!([[117.1, -31.9, 10.0], [147.2, -31.9, 10.0]]));
        assert!(
            e.contains("lies outside the DEM (it looks like longitude and latitude"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_geotiff_dem_reads_back_exactly_placed_by_its_tags_and_no_data_is_kept_off_the_road() {
        let (generated, dir, manifest) = written("geotiff", DemFormat::GeoTiff);
        let text = std::fs::read_to_string(&manifest).expect("manifest");
        assert!(
            text.contains("file = \"dem.tif\"") && !text.contains("west_m"),
            "the placement is in the GeoTIFF alone: {text}"
        );
        let map = read(&manifest).expect("read");
        let (a, b) = (&generated.terrain, &map.terrain);
        assert_eq!((a.n, a.res, a.x0, a.y0), (b.n, b.res, b.x0, b.y0));
        assert!(a.heights == b.heights, "float32 heights are stored exactly");
        let imported = world_of(&map, RoadCondition::Dry).expect("world");
        assert!((imported.route().length() - generated.route().length()).abs() < 0.05);

        // Placement given in the manifest as well must agree with the tags.
        let with = |extra: &str| {
            std::fs::write(
                &manifest,
                text.replace(
                    "file = \"dem.tif\"",
                    &format!("file = \"dem.tif\"\n{extra}"),
                ),
            )
            .expect("edit");
            read(&manifest).map(|_| ()).map_err(|e| e.to_string())
        };
        with(&format!("west_m = {}\nresolution_m = {}", a.x0, a.res)).expect("agrees");
        let e = with(&format!("south_m = {}", a.y0 + 5.0)).expect_err("disagrees");
        assert!(
            e.contains("map.toml: dem.south_m")
                && e.contains("disagrees with dem.tif's GeoTIFF tags"),
            "{e}"
        );
        std::fs::write(&manifest, &text).expect("restore");

        // No data (NaN) in a corner takes the lowest height; under the road
        // it is refused.
        let n = a.n;
        let mut heights: Vec<f32> = north_first(a).copied().collect();
        let at = georef_of(a);
        heights[0] = f32::NAN;
        crate::geotiff::write(&dir.join("dem.tif"), (n, n), &heights, at, None).expect("tif");
        let map = read(&manifest).expect("a hole off the road is filled");
        let lowest = a.heights.iter().copied().fold(f32::INFINITY, f32::min);
        assert_eq!(map.terrain.heights[(n - 1) * n], lowest);
        let p = generated.road.points[0];
        let (ix, iy) = (
            ((p.x - a.x0) / a.res).round() as usize,
            ((p.y - a.y0) / a.res).round() as usize,
        );
        heights[(n - 1 - iy) * n + ix] = f32::NAN;
        crate::geotiff::write(&dir.join("dem.tif"), (n, n), &heights, at, None).expect("tif");
        let e = read(&manifest)
            .expect_err("a hole under the road")
            .to_string();
        assert!(
            e.contains("dem.tif: has no data under road_centreline vertex 0"),
            "{e}"
        );
        // Nor under a machine that takes its height from the DEM (the
        // corner's hole, the road's filled again).
        heights[(n - 1 - iy) * n + ix] = a.heights[iy * n + ix];
        crate::geotiff::write(&dir.join("dem.tif"), (n, n), &heights, at, None).expect("tif");
        let geo_path = dir.join("regions.geojson");
        let geo = std::fs::read_to_string(&geo_path).expect("geojson");
        let mut v: Value = serde_json::from_str(&geo).expect("json");
        let corner = [a.x0, a.y0 + (n - 1) as f64 * a.res];
        let machine = |z: Option<f64>| {
            let mut c = vec![corner[0] + 0.1, corner[1] - 0.1];
            c.extend(z);
            json!({
                "type": "Feature",
                "properties": {"kind": "machine", "machine": "boulder", "heading_deg": 0.0},
                "geometry": {"type": "Point", "coordinates": c},
            })
        };
        v["features"]
            .as_array_mut()
            .expect("features")
            .push(machine(None));
        std::fs::write(&geo_path, v.to_string()).expect("edit");
        let e = read(&manifest)
            .expect_err("a hole under a machine")
            .to_string();
        assert!(
            e.contains("dem.tif: has no data under machine 1 (boulder)"),
            "{e}"
        );
        let last = v["features"].as_array_mut().expect("features").len() - 1;
        v["features"][last] = machine(Some(lowest.into()));
        std::fs::write(&geo_path, v.to_string()).expect("edit");
        read(&manifest).expect("a machine with its own height stands over a hole");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A route that turns at the junction, exported as a map: the exported
    /// scenario keeps its `[route]`, and on the map the ego takes the same
    /// way (the same lanes, its points to 2 cm) through the same junction,
    /// whose turns are built for it where no machine turns (a crossroads
    /// without `turn_share`).
    #[test]
    fn a_route_that_turns_exported_as_a_map_takes_the_same_way() {
        use crate::scenario::RouteTurn;
        let left = Scenario::load("haul-road-left-turn").expect("builtin");
        let mut tee = Scenario::load("haul-road-t-junction").expect("builtin");
        tee.route.turn = RouteTurn::Right;
        for (k, scn) in [left, tee].iter().enumerate() {
            let (generated, imported, dir) = exported(scn, scn.seed, &format!("turning-{k}"));
            let on_map = Scenario::from_file(&dir.join("scenario.toml")).expect("loads");
            assert_eq!(on_map.route, scn.route, "{}", scn.name);
            let ids = |w: &World| -> Vec<&str> {
                w.ego_legs.iter().map(|l| w.lanes[l.lane].id).collect()
            };
            assert_eq!(ids(&generated), ids(&imported), "{}", scn.name);
            assert_eq!(ids(&generated).len(), 3, "{}", scn.name);
            let (a, b) = (generated.route(), imported.route());
            assert!((a.length() - b.length()).abs() < 0.05, "{}", scn.name);
            for (p, q) in a.points.iter().zip(&b.points) {
                assert!(
                    (p.x - q.x).hypot(p.y - q.y) < 0.02,
                    "{}: {p:?} {q:?}",
                    scn.name
                );
            }
            // The same turn, through the same box.
            let turn = |w: &World| w.lanes[w.ego_legs[1].lane].turn.expect("a turn");
            let (ta, tb) = (turn(&generated), turn(&imported));
            assert_eq!(ta.radius, tb.radius, "{}", scn.name);
            assert!((ta.from_s - tb.from_s).abs() < 0.1 && (ta.to_s - tb.to_s).abs() < 0.1);
            let (ja, jb) = (&generated.junctions[0], &imported.junctions[0]);
            for (p, q) in ja.ring.iter().zip(&jb.ring) {
                assert!((p[0] - q[0]).hypot(p[1] - q[1]) < 0.02, "{}", scn.name);
            }
            let (ca, cb) = (generated.ego_crossing(0), imported.ego_crossing(0));
            let ((_, ea, xa), (_, eb, xb)) = (ca.expect("crosses"), cb.expect("crosses"));
            assert!(
                (ea - eb).abs() < 0.1 && (xa - xb).abs() < 0.1,
                "{}",
                scn.name
            );
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    /// The worlds of `scn` under `seed`, generated and from its exported
    /// map (through the exported scenario), and the map's directory.
    fn exported(scn: &Scenario, seed: u64, name: &str) -> (World, World, PathBuf) {
        let dir = tmp(name);
        let path = export(scn, seed, &dir, DemFormat::Png).expect("export");
        let on_map = Scenario::from_file(&path).expect("the exported scenario loads");
        assert!(on_map.junction.is_empty());
        let generated = crate::world::generate(scn, seed).expect("world");
        let imported = crate::world::generate(&on_map, seed).expect("map world");
        (generated, imported, dir)
    }

    /// The same junction in both worlds: its box, priority and share of
    /// turns, the same lanes in the same order (positions to 2 cm), the
    /// same turns (radius, where they leave and join) and the same
    /// crossings of the box with the same conflicts.
    fn same_junction(a: &World, b: &World) {
        let (ja, jb) = (&a.junctions[0], &b.junctions[0]);
        assert_eq!(
            (&ja.id, ja.priority_road, ja.turn_share),
            (&jb.id, jb.priority_road, jb.turn_share)
        );
        let near = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).hypot(p[1] - q[1]) < 0.02;
        assert!(near(
            [ja.centre[0], ja.centre[1]],
            [jb.centre[0], jb.centre[1]]
        ));
        assert!((ja.centre[2] - jb.centre[2]).abs() < 0.01);
        assert!(
            ja.ring.iter().zip(&jb.ring).all(|(p, q)| near(*p, *q)),
            "{:?} vs {:?}; {:?} vs {:?}",
            ja.ring,
            jb.ring,
            ja.centre,
            jb.centre
        );
        let ids = |w: &World| w.lanes.iter().map(|l| l.id).collect::<Vec<_>>();
        assert_eq!(ids(a), ids(b));
        for (la, lb) in a.lanes.iter().zip(&b.lanes) {
            let (pa, pb) = (&la.path, &lb.path);
            assert!(
                (pa.length() - pb.length()).abs() < 0.1,
                "{}: {} vs {} m",
                la.id,
                pa.length(),
                pb.length()
            );
            for s in (0..pa.length() as usize).step_by(5) {
                let (p, q) = (pa.at(s as f64), pb.at(s as f64));
                assert!(near([p.x, p.y], [q.x, q.y]), "{} at s = {s}", la.id);
                // A point on a region's edge (the box's) may fall either side
                // of it after the millimetre rounding.
                let on_edge =
                    pa.at(s as f64 - 1.0).speed_limit != pa.at(s as f64 + 1.0).speed_limit;
                assert!(
                    on_edge || (p.speed_limit - q.speed_limit).abs() < 1e-6,
                    "{} at {s}: {} vs {} m/s",
                    la.id,
                    p.speed_limit,
                    q.speed_limit
                );
            }
            match (la.turn, lb.turn) {
                (None, None) => {}
                (Some(t), Some(u)) => {
                    assert_eq!(
                        (t.from, t.to, t.radius),
                        (u.from, u.to, u.radius),
                        "{}",
                        la.id
                    );
                    assert!((t.from_s - u.from_s).abs() < 0.1 && (t.to_s - u.to_s).abs() < 0.1);
                }
                other => panic!("{}: {other:?}", la.id),
            }
        }
        assert_eq!(ja.crossings.len(), jb.crossings.len());
        for (ca, cb) in ja.crossings.iter().zip(&jb.crossings) {
            assert_eq!(
                (ca.lane, ca.road, ca.straight, ca.conflicts),
                (cb.lane, cb.road, cb.straight, cb.conflicts)
            );
            assert!((ca.entry_s - cb.entry_s).abs() < 1.1 && (ca.exit_s - cb.exit_s).abs() < 1.1);
        }
    }

    #[test]
    fn a_junction_on_a_grade_gives_the_climbing_lanes_the_way_where_the_site_says_so() {
        let mut scn = Scenario::load("haul-road-junction").expect("builtin");
        scn.junction.first_mut().expect("junction").uphill_first = true;
        let (generated, imported, dir) = exported(&scn, scn.seed, "junction-uphill");
        // The site's rule goes into the map and comes back; a generated
        // junction is level, so no lane climbs to it.
        for w in [&generated, &imported] {
            assert!(w.junctions[0].uphill_first);
            assert!(w.junctions[0].crossings.iter().all(|c| !c.uphill));
        }
        // The road centreline tilted to climb 4 % along the route: its
        // forward lane climbs to the box, the reverse lane comes down, the
        // crossing road's lanes stay level.
        let geo_path = dir.join("regions.geojson");
        let text = std::fs::read_to_string(&geo_path).expect("geojson");
        let mut v: Value = serde_json::from_str(&text).expect("json");
        let tilt = |v: &mut Value, rule: Value| {
            for f in v["features"].as_array_mut().expect("features") {
                if f["properties"]["kind"] == "crossing_centreline" {
                    f["properties"]["uphill_first"] = rule.clone();
                }
            }
        };
        for f in v["features"].as_array_mut().expect("features") {
            if f["properties"]["kind"] != "road_centreline" {
                continue;
            }
            let coords = f["geometry"]["coordinates"].as_array_mut().expect("coords");
            let mut run = 0.0;
            let mut prev: Option<(f64, f64)> = None;
            for c in coords {
                let (x, y) = (c[0].as_f64().expect("x"), c[1].as_f64().expect("y"));
                if let Some((px, py)) = prev {
                    run += (x - px).hypot(y - py);
                }
                prev = Some((x, y));
                c[2] = json!(c[2].as_f64().expect("z") + 0.04 * run);
            }
        }
        let climbing = |v: &Value| {
            std::fs::write(&geo_path, v.to_string()).expect("edit");
            let map = read(&dir.join("map.toml")).expect("read");
            let w = world_of(&map, RoadCondition::Dry).expect("world");
            let j = &w.junctions[0];
            let mut ids: Vec<&str> = j
                .crossings
                .iter()
                .filter(|c| c.uphill)
                .map(|c| w.lanes[c.lane].id)
                .collect();
            ids.sort_unstable();
            ids.dedup();
            ids
        };
        assert_eq!(climbing(&v), ["forward"]);
        tilt(&mut v, json!(false));
        assert!(
            climbing(&v).is_empty(),
            "without the site's rule nobody ranks by grade"
        );
        tilt(&mut v, json!("yes"));
        std::fs::write(&geo_path, v.to_string()).expect("edit");
        match read(&dir.join("map.toml")) {
            Err(e) => assert!(
                e.to_string()
                    .contains("properties.uphill_first must be true or false"),
                "{e}"
            ),
            Ok(_) => panic!("uphill_first = \"yes\" is refused"),
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_junction_written_and_read_back_is_the_same_junction() {
        use crate::scenario::{JunctionArms, JunctionPriority};
        let cross = Scenario::load("haul-road-junction").expect("builtin");
        let tee = Scenario::load("haul-road-t-junction").expect("builtin");
        // A turning crossroads, and a T on the other side on a left-hand
        // road without priority.
        let mut turning = cross.clone();
        turning.junction.first_mut().expect("junction").turn_share = Some(0.4);
        let mut left = tee.clone();
        left.road.traffic_side = TrafficSide::Left;
        let j = left.junction.first_mut().expect("junction");
        (j.arms, j.priority) = (JunctionArms::Left, JunctionPriority::None);
        for (k, scn) in [cross, tee, turning, left].iter().enumerate() {
            let (generated, imported, dir) = exported(scn, scn.seed, &format!("junction-{k}"));
            assert_eq!(imported.junctions.len(), 1, "{}", scn.name);
            same_regions(&generated, &imported);
            same_junction(&generated, &imported);
            let turns = imported.lanes.iter().filter(|l| l.turn.is_some()).count();
            assert_eq!(turns, [0, 4, 8, 4][k], "{}", scn.name);
            // Written again and read back, the same junction again.
            let again = tmp(&format!("junction-{k}-again"));
            let name = format!("{}-map", scn.name);
            let side = scn.road.traffic_side;
            let manifest =
                write(&imported, &name, side, 1.8, &again, DemFormat::Png).expect("write");
            let map = read(&manifest).expect("read again");
            let twice = world_of(&map, scn.road.condition).expect("world again");
            same_junction(&imported, &twice);
            let _ = std::fs::remove_dir_all(&dir);
            let _ = std::fs::remove_dir_all(&again);
        }
    }

    /// The exported T-junction's map with its crossing feature edited by
    /// `edit` (its properties and coordinates): the world read from it, or
    /// the error.
    fn tee_edited(name: &str, edit: impl Fn(&mut Value)) -> Result<World, String> {
        let scn = Scenario::load("haul-road-t-junction").expect("builtin");
        let dir = tmp(name);
        export(&scn, scn.seed, &dir, DemFormat::Png).expect("export");
        let geo_path = dir.join("regions.geojson");
        let mut v: Value =
            serde_json::from_str(&std::fs::read_to_string(&geo_path).expect("geojson"))
                .expect("json");
        let features = v["features"].as_array_mut().expect("features");
        let crossing = features
            .iter_mut()
            .find(|f| f["properties"]["kind"] == "crossing_centreline")
            .expect("the crossing road is written");
        edit(crossing);
        std::fs::write(&geo_path, v.to_string()).expect("edit");
        let out = read(&dir.join("map.toml"))
            .map_err(|e| e.to_string())
            .and_then(|m| world_of(&m, RoadCondition::Dry).map_err(|e| e.to_string()));
        let _ = std::fs::remove_dir_all(&dir);
        out
    }

    #[test]
    fn a_crossing_road_drawn_the_other_way_or_a_little_across_the_road_is_the_same_t() {
        let scn = Scenario::load("haul-road-t-junction").expect("builtin");
        let generated = crate::world::generate(&scn, scn.seed).expect("world");
        // From the road outwards, starting 4 m past the centreline.
        let imported = tee_edited("tee-reversed", |f| {
            let c = f["geometry"]["coordinates"].as_array_mut().expect("coords");
            c.reverse();
            let (a, b) = (c[0].clone(), c[1].clone());
            let at = |p: &Value, i: usize| p[i].as_f64().expect("number");
            let len = (at(&b, 0) - at(&a, 0)).hypot(at(&b, 1) - at(&a, 1));
            let start = [0, 1].map(|i| at(&a, i) - 4.0 * (at(&b, i) - at(&a, i)) / len);
            c[0] = json!([start[0], start[1], at(&a, 2)]);
        })
        .expect("a T drawn from the road");
        let ids = |w: &World| w.lanes.iter().map(|l| l.id).collect::<Vec<_>>();
        assert_eq!(ids(&generated), ids(&imported));
        let radii = |w: &World| {
            w.lanes
                .iter()
                .filter_map(|l| l.turn.map(|t| t.radius))
                .collect::<Vec<_>>()
        };
        assert_eq!(radii(&generated), radii(&imported));
        let (ja, jb) = (&generated.junctions[0], &imported.junctions[0]);
        assert!((ja.centre[0] - jb.centre[0]).hypot(ja.centre[1] - jb.centre[1]) < 0.05);
        let conflicts = |w: &World| {
            w.junctions[0]
                .crossings
                .iter()
                .map(|c| c.conflicts)
                .collect::<Vec<_>>()
        };
        assert_eq!(conflicts(&generated), conflicts(&imported));
    }

    #[test]
    fn a_crossing_road_that_cannot_be_a_junction_is_refused_naming_its_feature() {
        let coord = |f: &Value, k: usize, i: usize| {
            f["geometry"]["coordinates"][k][i].as_f64().expect("number")
        };
        let expect = |name: &str, needle: &str, edit: &dyn Fn(&mut Value)| {
            let e = tee_edited(name, edit)
                .err()
                .unwrap_or_else(|| panic!("{name} must fail"));
            assert!(
                e.contains("regions.geojson") && e.contains(needle),
                "{e:?} lacks {needle:?}"
            );
        };
        // Bent: a middle vertex 3 m off its line.
        expect(
            "tee-bent",
            "vertex 1 lies 3.0 m off the straight line",
            &|f| {
                let mid: Vec<f64> = (0..3)
                    .map(|i| (coord(f, 0, i) + coord(f, 1, i)) / 2.0)
                    .collect();
                let (dx, dy) = (
                    coord(f, 1, 0) - coord(f, 0, 0),
                    coord(f, 1, 1) - coord(f, 0, 1),
                );
                let l = dx.hypot(dy);
                let m = json!([mid[0] - 3.0 * dy / l, mid[1] + 3.0 * dx / l, mid[2]]);
                f["geometry"]["coordinates"]
                    .as_array_mut()
                    .expect("coords")
                    .insert(1, m);
            },
        );
        // Short of the road by 40 m.
        expect("tee-short", "does not meet the road_centreline", &|f| {
            let (dx, dy) = (
                coord(f, 1, 0) - coord(f, 0, 0),
                coord(f, 1, 1) - coord(f, 0, 1),
            );
            let l = dx.hypot(dy);
            for i in 0..2 {
                let d = [dx, dy][i];
                f["geometry"]["coordinates"][1][i] = json!(coord(f, 1, i) - 40.0 * d / l);
            }
        });
        // At 40 degrees to the road: its far end swung round its end on
        // the road.
        expect("tee-skew", "at 40 degrees; 60 to 120", &|f| {
            let (ex, ey) = (coord(f, 1, 0), coord(f, 1, 1));
            let (dx, dy) = (coord(f, 0, 0) - ex, coord(f, 0, 1) - ey);
            let l = dx.hypot(dy);
            let (c, s) = (50f64.to_radians().cos(), 50f64.to_radians().sin());
            let (rx, ry) = ((c * dx - s * dy) / l, (s * dx + c * dy) / l);
            f["geometry"]["coordinates"][0][0] = json!(ex + 150.0 * rx);
            f["geometry"]["coordinates"][0][1] = json!(ey + 150.0 * ry);
        });
        // An arm of 60 m.
        expect("tee-short-arm", "has an arm of 60 m", &|f| {
            let (dx, dy) = (
                coord(f, 0, 0) - coord(f, 1, 0),
                coord(f, 0, 1) - coord(f, 1, 1),
            );
            let l = dx.hypot(dy);
            for (i, d) in [dx, dy].into_iter().enumerate() {
                f["geometry"]["coordinates"][0][i] = json!(coord(f, 1, i) + 60.0 * d / l);
            }
        });
        expect("tee-priority", "properties.priority is \"left\"", &|f| {
            f["properties"]["priority"] = json!("left");
        });
        expect(
            "tee-share",
            "properties.turn_share must be a number between 0 and 1",
            &|f| {
                f["properties"]["turn_share"] = json!(1.5);
            },
        );
        expect(
            "tee-widths",
            "properties.half_widths_m is for the road_centreline",
            &|f| {
                f["properties"]["half_widths_m"] = json!([9.0, 9.0]);
            },
        );
        expect(
            "tee-kind",
            "must be LineString for a crossing_centreline",
            &|f| {
                f["geometry"]["type"] = json!("Point");
            },
        );
        // 30 m across the road's end of it: no arm either way.
        expect("tee-no-arm", "has no arm", &|f| {
            let (ex, ey) = (coord(f, 1, 0), coord(f, 1, 1));
            let (dx, dy) = (coord(f, 0, 0) - ex, coord(f, 0, 1) - ey);
            let l = dx.hypot(dy);
            let z = coord(f, 1, 2);
            f["geometry"]["coordinates"] = json!([
                [ex + 15.0 * dx / l, ey + 15.0 * dy / l, z],
                [ex - 15.0 * dx / l, ey - 15.0 * dy / l, z]
            ]);
        });
        // Along its line, but out to its far end and back to the middle.
        expect("tee-back", "turns back on itself", &|f| {
            let mid: Vec<f64> = (0..3)
                .map(|i| (coord(f, 0, i) + coord(f, 1, i)) / 2.0)
                .collect();
            let c = f["geometry"]["coordinates"].as_array_mut().expect("coords");
            c.push(json!(mid));
        });
    }

    #[test]
    fn a_second_crossing_road_on_the_first_or_crossing_traffic_without_one_is_refused() {
        let scn = Scenario::load("haul-road-t-junction").expect("builtin");
        let dir = tmp("tee-two");
        let path = export(&scn, scn.seed, &dir, DemFormat::Png).expect("export");
        let geo_path = dir.join("regions.geojson");
        let text = std::fs::read_to_string(&geo_path).expect("geojson");
        let mut v: Value = serde_json::from_str(&text).expect("json");
        let features = v["features"].as_array_mut().expect("features");
        let crossing = features
            .iter()
            .find(|f| f["properties"]["kind"] == "crossing_centreline")
            .cloned()
            .expect("crossing");
        features.push(crossing);
        std::fs::write(&geo_path, v.to_string()).expect("edit");
        let map = read(&dir.join("map.toml")).expect("two crossings read");
        let e = world_of(&map, RoadCondition::Dry)
            .map(|_| ())
            .expect_err("two crossings on one another")
            .to_string();
        assert!(
            e.contains("meets the road_centreline 0 m from the junction of features[")
                && e.contains("junctions lie 150 m or more apart along the road"),
            "{e}"
        );
        // Without its crossing road, the exported scenario's crossing
        // traffic has nowhere to drive.
        std::fs::write(&geo_path, &text).expect("restore");
        drop_features(&geo_path, "crossing_centreline");
        let on_map = Scenario::from_file(&path).expect("scenario");
        assert!(on_map.traffic.crossing_per_km > 0.0);
        let e = crate::world::generate(&on_map, scn.seed)
            .expect_err("no crossing road")
            .to_string();
        assert!(
            e.contains("traffic.crossing_per_km: the map has no crossing road"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Two crossing roads that cross each other off the road are found;
    /// ones that only come near, or meet end to end, are not.
    #[test]
    fn crossing_roads_that_meet_each_other_are_found() {
        let line = |a: [f64; 2], b: [f64; 2]| Route {
            points: [a, b]
                .iter()
                .map(|p| RoutePoint {
                    x: p[0],
                    y: p[1],
                    z: 0.0,
                    s: 0.0,
                    heading: 0.0,
                    speed_limit: 10.0,
                    half_width: 10.0,
                })
                .collect(),
        };
        let first = line([0.0, -300.0], [0.0, 300.0]);
        assert!(crate::junction::segments_meet(
            &first,
            &line([-200.0, 0.0], [200.0, 100.0])
        ));
        assert!(!crate::junction::segments_meet(
            &first,
            &line([20.0, -300.0], [20.0, 300.0])
        ));
        assert!(!crate::junction::segments_meet(
            &first,
            &line([10.0, 0.0], [200.0, 100.0])
        ));
        assert!(!crate::junction::segments_meet(
            &first,
            &line([0.0, 300.0], [200.0, 400.0])
        ));
    }

    /// A drivable region's `condition` sets the road's there (the deciding
    /// region's), a scenario's `[[road_patch]]` goes over it, and a bad one
    /// is refused naming it.
    #[test]
    fn a_region_in_a_condition_of_its_own_sets_the_road_there() {
        let dir = tmp("condition");
        let scn = Scenario::load("haul-road-short").expect("builtin");
        let path = export(&scn, 11, &dir, DemFormat::Png).expect("export");
        let manifest = dir.join("map.toml");
        let geo_path = dir.join("regions.geojson");
        let geo = std::fs::read_to_string(&geo_path).expect("geojson");
        let with = |kind: &str, condition: Value| {
            let mut v: Value = serde_json::from_str(&geo).expect("json");
            let f = v["features"]
                .as_array_mut()
                .expect("features")
                .iter_mut()
                .find(|f| f["properties"]["kind"] == kind)
                .expect("the region");
            f["properties"]["condition"] = condition;
            std::fs::write(&geo_path, v.to_string()).expect("edit");
        };
        with("ramp", json!("muddy"));
        let map = read(&manifest).expect("read");
        let w = world_of(&map, RoadCondition::Dry).expect("world");
        let ramp = map
            .regions
            .all()
            .iter()
            .find(|r| r.kind == RegionKind::Ramp)
            .expect("ramp")
            .id
            .clone();
        let (mut on, mut off) = (0, 0);
        for p in w.road.points.iter() {
            let deciding = map.regions.at(p.x, p.y).map(|r| r.id.clone());
            let c = w.terrain.condition_at(p.x, p.y);
            if deciding.as_ref() == Some(&ramp) {
                on += usize::from(c == Some(RoadCondition::Muddy));
            } else {
                off += usize::from(c.is_some());
            }
        }
        assert!(
            on > 20 && off == 0,
            "{on} ramp points muddy, {off} others not dry"
        );
        // Written back, the region keeps its condition.
        let again = tmp("condition-again");
        let m2 = write(&w, "t", TrafficSide::Right, 1.8, &again, DemFormat::Png).expect("write");
        let back = read(&m2).expect("read again");
        assert_eq!(back.conditions, vec![(ramp.clone(), RoadCondition::Muddy)]);
        let _ = std::fs::remove_dir_all(&again);
        // On the map, a patch in the scenario goes over the region's.
        let mut scn = Scenario::from_file(&path).expect("the exported scenario");
        let first = w
            .road
            .points
            .iter()
            .find(|p| map.regions.at(p.x, p.y).is_some_and(|r| r.id == ramp))
            .expect("on the ramp");
        scn.road_patch = vec![crate::scenario::RoadPatchSpec {
            s_m: first.s + 5.0,
            length_m: 10.0,
            condition: RoadCondition::Wet,
        }];
        let patched = crate::world::generate(&scn, 1).expect("map world");
        let mid = patched.road.at(first.s + 10.0);
        assert_eq!(
            patched.terrain.condition_at(mid.x, mid.y),
            Some(RoadCondition::Wet)
        );
        let later = patched.road.at(first.s + 25.0);
        assert_eq!(
            patched.terrain.condition_at(later.x, later.y),
            Some(RoadCondition::Muddy)
        );
        with("ramp", json!("icy"));
        let e = read(&manifest).expect_err("icy").to_string();
        assert!(e.contains("properties.condition is \"icy\""), "{e}");
        with("berm", json!("wet"));
        let e = read(&manifest).expect_err("a wet berm").to_string();
        assert!(
            e.contains("properties.condition is for drivable regions; a berm"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_map_files_name_the_file_and_the_field() {
        let scn = Scenario::load("haul-road-short").expect("builtin");
        let w = crate::world::generate(&scn, 3).expect("world");
        let dir = tmp("bad");
        let manifest = write(&w, "t", TrafficSide::Left, 1.8, &dir, DemFormat::Png).expect("write");
        let geo_path = dir.join("regions.geojson");
        let geo = std::fs::read_to_string(&geo_path).expect("geojson");
        let expect_err = |needle: &str| {
            let e = read(&manifest).expect_err("must fail").to_string();
            assert!(e.contains(needle), "{e:?} lacks {needle:?}");
        };
        std::fs::write(
            &geo_path,
            geo.replacen("\"kind\":\"berm\"", "\"kind\":\"windrow\"", 1),
        )
        .expect("edit");
        expect_err("features[");
        expect_err(
            "\"windrow\" is not road_centreline, crossing_centreline, machine or a region kind",
        );
        // A machine: a Point, of a known kind, facing a stated way.
        let machine = |props: Value, geometry: Value| {
            let mut v: Value = serde_json::from_str(&geo).expect("json");
            let mut f = json!({"type": "Feature", "properties": {"id": "m", "kind": "machine"}});
            for (k, val) in props.as_object().expect("props") {
                f["properties"][k] = val.clone();
            }
            f["geometry"] = geometry;
            v["features"].as_array_mut().expect("features").push(f);
            std::fs::write(&geo_path, v.to_string()).expect("edit");
        };
        let (mx, my) = (w.road.points[40].x, w.road.points[40].y);
        let point = json!({"type": "Point", "coordinates": [mx, my]});
        machine(
            json!({"machine": "dragline", "heading_deg": 0.0}),
            point.clone(),
        );
        expect_err("properties.machine \"dragline\" is not one of excavator, wheel-loader");
        machine(json!({"machine": "excavator"}), point.clone());
        expect_err("properties.heading_deg is missing or not a number");
        machine(
            json!({"machine": "excavator", "heading_deg": 90.0}),
            json!({"type": "LineString", "coordinates": [[mx, my], [mx + 1.0, my]]}),
        );
        expect_err("geometry.type must be Point for a machine");
        machine(
            json!({"machine": "boulder", "heading_deg": 0.0}),
            json!({"type": "Point", "coordinates": [mx + 1e5, my]}),
        );
        expect_err("machine 1 (boulder, the file's machine features counted from 1) at");
        machine(json!({"machine": "boulder", "heading_deg": 30.0}), point);
        let m = read(&manifest).expect("a boulder on the map").machines;
        assert_eq!(m.len(), 1);
        assert_eq!(m[0].kind, crate::traffic::MachineKind::Boulder);
        assert!((m[0].heading - 30f64.to_radians()).abs() < 1e-12);
        // Without a height, it stands on the DEM.
        let dem_z = w.terrain.height_at(mx, my);
        assert!(
            (m[0].base[2] - dem_z).abs() < 0.01,
            "{} vs {dem_z}",
            m[0].base[2]
        );
        let mut v: Value = serde_json::from_str(&geo).expect("json");
        v["features"].as_array_mut().expect("features").pop();
        std::fs::write(&geo_path, v.to_string()).expect("edit");
        expect_err("no LineString feature of kind road_centreline");
        let mut v: Value = serde_json::from_str(&geo).expect("json");
        let road = v["features"]
            .as_array_mut()
            .expect("features")
            .iter_mut()
            .find(|f| f["properties"]["kind"] == "road_centreline")
            .expect("centreline");
        road["properties"]["half_widths_m"]
            .as_array_mut()
            .expect("widened curves")
            .pop();
        std::fs::write(&geo_path, v.to_string()).expect("edit");
        expect_err("properties.half_widths_m must be an array of");
        std::fs::write(&geo_path, "{\"type\": \"Feature\"").expect("edit");
        expect_err("regions.geojson: not JSON");
        std::fs::write(&geo_path, &geo).expect("restore");
        read(&manifest).expect("restored map reads");
        let text = std::fs::read_to_string(&manifest).expect("manifest");
        let west = text
            .lines()
            .find(|l| l.starts_with("west_m"))
            .expect("west_m");
        std::fs::write(&manifest, text.replace(west, "")).expect("edit");
        expect_err(
            "map.toml: dem.west_m is missing: a PNG DEM is placed and scaled by the manifest",
        );
        std::fs::write(&manifest, text.replace("dem.png", "dem.jpg")).expect("edit");
        expect_err("dem.file \"dem.jpg\" is neither a PNG (.png) nor a GeoTIFF (.tif, .tiff)");
        std::fs::write(&manifest, &text).expect("restore");
        // An 8-bit image is not a DEM.
        write_gray_png(&dir.join("dem.png"), (4, 4), png::BitDepth::Eight, &[0; 16]).expect("png");
        expect_err("dem.png: is Grayscale at Eight bits; a DEM is a 16-bit grayscale PNG");
        std::fs::write(&manifest, "format = \"mineloop-map/9\"").expect("edit");
        expect_err("missing field");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A survey whose GeoTIFF says its heights are in feet
    /// (`VerticalUnitsGeoKey` 9002) is refused until the manifest gives the
    /// scale, and then read in metres.
    #[test]
    fn heights_in_feet_need_the_scale_that_says_so() {
        let (generated, dir, manifest) = written_far("utm-feet");
        let t = &generated.terrain;
        // The same grid, its heights in feet, with GDAL's keys for it.
        let feet: Vec<f32> = north_first(t).map(|h| h / 0.3048).collect();
        let r = t.res;
        let corner = [
            t.x0 + 500_000.0 - r / 2.0,
            t.y0 + (t.n - 1) as f64 * r + 7_000_000.0 + r / 2.0,
        ];
        let keys = [(1024, 1), (3072, 32750), (4099, 9002)];
        crate::geotiff::write_with_keys(&dir.join("dem.tif"), (t.n, t.n), &feet, corner, r, &keys);
        let e = match read(&manifest) {
            Ok(_) => panic!("heights in feet without a scale are refused"),
            Err(e) => e.to_string(),
        };
        assert!(
            e.contains("dem.tif")
                && e.contains("heights in feet")
                && e.contains("height_scale_m = 0.3048000"),
            "{e}"
        );
        let text = std::fs::read_to_string(&manifest).expect("manifest");
        let scaled = text.replace(
            "file = \"dem.tif\"",
            "file = \"dem.tif\"\nheight_scale_m = 0.3048",
        );
        assert_ne!(scaled, text);
        std::fs::write(&manifest, scaled).expect("write");
        let map = read(&manifest).expect("read with the scale");
        let worst = map
            .terrain
            .heights
            .iter()
            .zip(&t.heights)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-3, "heights in metres within {worst} m");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_rectangular_dem_is_padded_to_a_square_with_its_edge_heights() {
        let dir = tmp("rect");
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("dem.png");
        // Row 0 (north) is 10, 20, 30; row 1 (south) is 1, 2, 3.
        let vals: [u16; 6] = [10, 20, 30, 1, 2, 3];
        let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
        write_gray_png(&path, (3, 2), png::BitDepth::Sixteen, &bytes).expect("png");
        let spec = DemSpec {
            file: "dem.png".into(),
            west_m: Some(100.0),
            south_m: Some(200.0),
            resolution_m: Some(2.0),
            height_offset_m: Some(-1.0),
            height_scale_m: Some(0.5),
        };
        let (t, missing) = read_dem(&dir.join("map.toml"), &spec).expect("dem");
        assert!(!missing.iter().any(|&m| m));
        assert_eq!(t.n, 3);
        assert_eq!(t.height_at(100.0, 200.0), -1.0 + 0.5);
        assert_eq!(t.height_at(104.0, 202.0), -1.0 + 15.0);
        assert_eq!(
            t.height_at(104.0, 204.0),
            -1.0 + 15.0,
            "the north row repeats"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_exported_scenario_drives_the_same_road_and_bad_ones_name_the_field() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        scn.road.condition = crate::scenario::RoadCondition::Wet;
        let dir = tmp("scenario");
        let path = export(&scn, 5, &dir, DemFormat::Png).expect("export");
        let on_map = Scenario::from_file(&path).expect("the exported scenario loads");
        assert_eq!(on_map.seed, 5);
        assert_eq!(on_map.road.condition, crate::scenario::RoadCondition::Wet);
        assert_eq!(on_map.road.half_width_m, scn.road.half_width_m);
        assert!((on_map.road.length_m - scn.road.length_m).abs() < 1.0);
        assert_eq!(
            (on_map.traffic.clone(), on_map.lidar.clone()),
            (scn.traffic.clone(), scn.lidar.clone())
        );
        let file = &on_map.map.as_ref().expect("map").file;
        assert!(Path::new(file).is_absolute(), "{file}");
        // The logged form reads back the same from anywhere.
        let again = Scenario::parse(&on_map.to_toml(), "/elsewhere/logged.toml").expect("logged");
        assert_eq!(again, on_map);
        let generated = crate::world::generate(&scn, 5).expect("world");
        let imported = crate::world::generate(&on_map, 5).expect("map world");
        assert_eq!(generated.regions.all().len(), imported.regions.all().len());
        let (a, b) = (generated.route(), imported.route());
        assert!(
            (a.length() - b.length()).abs() < 0.05,
            "{} vs {}",
            a.length(),
            b.length()
        );

        let text = std::fs::read_to_string(&path).expect("scenario");
        let origin = path.display().to_string();
        let err = |t: &str| {
            Scenario::parse(t, &origin)
                .expect_err("must fail")
                .to_string()
        };
        let e = err(&format!(
            "{text}\n[terrain]\nsize_m = 1.0\nresolution_m = 1.0\nrelief_m = 0.0\n"
        ));
        assert!(e.contains("field `terrain` comes from the map"), "{e}");
        let e = err(&text.replace("file = \"map.toml\"", "file = \"nowhere.toml\""));
        assert!(
            e.contains("field `map.file`") && e.contains("nowhere.toml"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
