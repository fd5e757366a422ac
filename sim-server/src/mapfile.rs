//! Map files: a mine as a digital elevation model and semantic regions, so
//! a drone survey can be driven, and a generated mine can be written out,
//! edited and read back. The format is documented in `docs/MAPS.md`:
//!
//! - `map.toml`, the manifest: the DEM's placement and height encoding, the
//!   regions file, the traffic side;
//! - the DEM, a 16-bit grayscale PNG (row 0 north), height =
//!   `height_offset_m + value * height_scale_m`;
//! - the regions, a GeoJSON FeatureCollection in the DEM's metric
//!   coordinates: `Polygon`/`MultiPolygon` features with a `kind` (see
//!   [`RegionKind::name`]), an `id` and an optional `speed_limit_kmh`, and
//!   one `LineString` of kind `road_centreline` (3-D positions, with
//!   `half_width_m` and `speed_limit_kmh`) that the route and lanes follow.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::regions::{Region, RegionKind, Regions};
use crate::scenario::{MapSpec, Scenario, TrafficSide};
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

/// `[dem]`: where the elevation model lies and how heights are encoded.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DemSpec {
    /// The PNG, relative to the manifest.
    pub file: String,
    /// x of the first column's centre (m).
    pub west_m: f64,
    /// y of the last row's centre (m): row 0 is the north edge.
    pub south_m: f64,
    /// Pixel spacing (m), the same along both axes.
    pub resolution_m: f64,
    /// Height of value 0 (m).
    pub height_offset_m: f64,
    /// Metres per step of the 16-bit value.
    pub height_scale_m: f64,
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
    /// Half of the carriageway (m).
    pub half_width_m: f64,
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
}

/// Millimetres: coordinates in map files are rounded to them, so a map
/// written, read and written again gives the same bytes.
fn mm(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// Writes `world` as a map into `dir`: `map.toml`, `dem.png` and
/// `regions.geojson`. Returns the manifest's path.
pub fn write(
    world: &World,
    name: &str,
    side: TrafficSide,
    berm_height_m: f64,
    dir: &Path,
) -> Result<PathBuf, MapError> {
    std::fs::create_dir_all(dir).map_err(|e| fail(dir, format!("cannot create: {e}")))?;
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
    let manifest = Manifest {
        format: FORMAT.into(),
        name: name.into(),
        traffic_side: side,
        berm_height_m,
        dem: DemSpec {
            file: "dem.png".into(),
            west_m: t.x0,
            south_m: t.y0,
            resolution_m: t.res,
            height_offset_m: offset,
            height_scale_m: scale,
        },
        regions: RegionsSpec {
            file: "regions.geojson".into(),
        },
    };
    let dem_path = dir.join(&manifest.dem.file);
    let mut data = Vec::with_capacity(t.n * t.n * 2);
    for row in 0..t.n {
        let iy = t.n - 1 - row;
        for ix in 0..t.n {
            let v = ((t.heights[iy * t.n + ix] as f64 - offset) / scale)
                .round()
                .clamp(0.0, 65_535.0) as u16;
            data.extend_from_slice(&v.to_be_bytes());
        }
    }
    write_gray_png(&dem_path, (t.n, t.n), png::BitDepth::Sixteen, &data)?;

    let mut features: Vec<Value> = world
        .regions
        .all()
        .iter()
        .map(|r| {
            let rings: Vec<Vec<[f64; 2]>> = r
                .rings
                .iter()
                .map(|ring| {
                    let mut v: Vec<[f64; 2]> = ring.iter().map(|p| [mm(p[0]), mm(p[1])]).collect();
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
    features.push(json!({
        "type": "Feature",
        "properties": {
            "id": "road",
            "kind": "road_centreline",
            "half_width_m": road.first().map_or(0.0, |p| p.half_width),
            "speed_limit_kmh": road_limit,
        },
        "geometry": {
            "type": "LineString",
            "coordinates": road.iter().map(|p| [mm(p.x), mm(p.y), mm(p.z)]).collect::<Vec<_>>(),
        },
    }));
    let geo = json!({"type": "FeatureCollection", "name": name, "features": features});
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
pub fn export(scn: &Scenario, seed: u64, dir: &Path) -> Result<PathBuf, MapError> {
    // The map is the mine without the scenario's work zones: the exported
    // scenario keeps them, and adds them (cones and regions) on the map.
    if scn.junction.is_some() {
        return Err(fail(
            dir,
            "the scenario has a [junction]: the map format has one road centreline and no lane graph yet, so a crossing road cannot be exported",
        ));
    }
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
    )?;
    let mut on_map = scn.clone();
    // The map holds the pads, the face and the dump edge as terrain and
    // regions, and the route as its centreline.
    on_map.loading_area = None;
    on_map.dumping_area = None;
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
        if !(v.is_finite() && v > 0.0) {
            return Err(fail(path, format!("{field} must be a positive number")));
        }
    }
    for (field, v) in [
        ("dem.west_m", d.west_m),
        ("dem.south_m", d.south_m),
        ("dem.height_offset_m", d.height_offset_m),
    ] {
        if !v.is_finite() {
            return Err(fail(path, format!("{field} must be a number")));
        }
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
    /// The DEM's width and height (pixels).
    pub dem_pixels: (usize, usize),
    /// The regions, in file order.
    pub regions: Vec<Region>,
    /// The road the route follows.
    pub centreline: Centreline,
}

impl Outline {
    /// Nodes a side of the square terrain (a rectangular DEM is padded).
    pub fn terrain_nodes(&self) -> usize {
        self.dem_pixels.0.max(self.dem_pixels.1)
    }

    /// Side of the square terrain (m).
    pub fn terrain_size_m(&self) -> f64 {
        self.manifest.dem.resolution_m * (self.terrain_nodes() - 1) as f64
    }
}

/// Reads a map's manifest, its DEM's header and its regions, and checks
/// that the centreline lies on the DEM.
pub fn outline(path: &Path) -> Result<Outline, MapError> {
    let manifest = read_manifest(path)?;
    let dem_path = beside(path, &manifest.dem.file);
    let (_, dem_pixels) = open_dem(&dem_path)?;
    let geo_path = beside(path, &manifest.regions.file);
    let (regions, centreline) = read_regions(&geo_path)?;
    let o = Outline {
        manifest,
        dem_pixels,
        regions,
        centreline,
    };
    let (x0, y0, size) = (
        o.manifest.dem.west_m,
        o.manifest.dem.south_m,
        o.terrain_size_m(),
    );
    for (i, p) in o.centreline.points.iter().enumerate() {
        let inside = (x0..=x0 + size).contains(&p[0]) && (y0..=y0 + size).contains(&p[1]);
        if !inside {
            return Err(fail(
                &geo_path,
                format!(
                    "road_centreline vertex {i} ({:.1}, {:.1}) lies outside the DEM",
                    p[0], p[1]
                ),
            ));
        }
    }
    Ok(o)
}

/// Reads a whole map from its manifest.
pub fn read(path: &Path) -> Result<Map, MapError> {
    let o = outline(path)?;
    let terrain = read_dem(&beside(path, &o.manifest.dem.file), &o.manifest.dem)?;
    Ok(Map {
        manifest: o.manifest,
        terrain,
        regions: Regions::new(o.regions),
        centreline: o.centreline,
    })
}

/// A DEM opened, its header read.
type DemReader = png::Reader<std::io::BufReader<std::fs::File>>;

/// Opens a DEM and checks its header: a 16-bit grayscale PNG of 2 to 4097
/// pixels a side. Returns the reader, ready for the pixels, and the size.
fn open_dem(path: &Path) -> Result<(DemReader, (usize, usize)), MapError> {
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
    if w < 2 || h < 2 || w.max(h) > 4097 {
        return Err(fail(
            path,
            format!("is {w} x {h}; a DEM is 2 to 4097 pixels a side"),
        ));
    }
    Ok((reader, (w, h)))
}

fn read_dem(path: &Path, spec: &DemSpec) -> Result<Terrain, MapError> {
    let (mut reader, (w, h)) = open_dem(path)?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| fail(path, "the image is too large"))?;
    let mut buf = vec![0u8; size];
    reader
        .next_frame(&mut buf)
        .map_err(|e| fail(path, format!("cannot decode: {e}")))?;
    let n = w.max(h);
    let mut heights = vec![0f32; n * n];
    for iy in 0..n {
        // Row 0 of the image is the north edge, the last row is `south_m`;
        // past the image (a rectangular DEM) the edge row or column repeats.
        let row = (h - 1).saturating_sub(iy.min(h - 1));
        for ix in 0..n {
            let c = ix.min(w - 1);
            let k = (row * w + c) * 2;
            let v = u16::from_be_bytes([buf[k], buf[k + 1]]);
            heights[iy * n + ix] = (spec.height_offset_m + v as f64 * spec.height_scale_m) as f32;
        }
    }
    Ok(Terrain {
        n,
        res: spec.resolution_m,
        x0: spec.west_m,
        y0: spec.south_m,
        heights,
        surface: vec![Surface::Rock; n * n],
    })
}

fn read_regions(path: &Path) -> Result<(Vec<Region>, Centreline), MapError> {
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
        if kind == "road_centreline" {
            if gtype != "LineString" {
                return Err(bad(
                    "geometry.type",
                    "must be LineString for a road_centreline",
                ));
            }
            if centreline.is_some() {
                return Err(bad(
                    "properties.kind",
                    "is a second road_centreline; a map has one",
                ));
            }
            let points = positions(coords)
                .ok_or_else(|| bad("geometry.coordinates", "must be [x, y, z] positions"))?;
            if points.len() < 2 {
                return Err(bad("geometry.coordinates", "needs at least two positions"));
            }
            let c = Centreline {
                points,
                half_width_m: number("half_width_m")?
                    .ok_or_else(|| bad("properties.half_width_m", "is missing"))?,
                speed_limit_kmh: number("speed_limit_kmh")?
                    .ok_or_else(|| bad("properties.speed_limit_kmh", "is missing"))?,
            };
            if c.length() < 20.0 {
                return Err(bad("geometry.coordinates", "is shorter than 20 m"));
            }
            centreline = Some(c);
            continue;
        }
        let kind = RegionKind::from_name(kind).ok_or_else(|| {
            let names: Vec<_> = RegionKind::ALL.iter().map(|k| k.name()).collect();
            bad(
                "properties.kind",
                &format!(
                    "{kind:?} is not road_centreline or a region kind ({})",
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
    Ok((regions, centreline))
}

/// `[[x, y(, z)], ...]` as `[x, y, z]` (z NaN where absent).
fn positions(v: &Value) -> Option<Vec<[f64; 3]>> {
    v.as_array()?
        .iter()
        .map(|p| {
            let a = p.as_array()?;
            let x = a.first()?.as_f64()?;
            let y = a.get(1)?.as_f64()?;
            let z = a.get(2).and_then(Value::as_f64).unwrap_or(f64::NAN);
            (x.is_finite() && y.is_finite()).then_some([x, y, z])
        })
        .collect()
}

/// The world of a map: the DEM's heights, surfaces from the regions (road
/// where a truck may drive, berm on berms, rock elsewhere), the route along
/// the centreline at its own heights (the DEM's where a vertex has none)
/// with each point's limit from the region it is in, and the two lanes on
/// the map's traffic side.
pub fn world_of(map: &Map) -> World {
    let mut terrain = map.terrain.clone();
    let n = terrain.n;
    for iy in 0..n {
        for ix in 0..n {
            let (x, y) = (
                terrain.x0 + ix as f64 * terrain.res,
                terrain.y0 + iy as f64 * terrain.res,
            );
            terrain.surface[iy * n + ix] = match map.regions.at(x, y) {
                Some(r) if r.kind.traversable() => Surface::Road,
                Some(r) if r.kind == RegionKind::Berm => Surface::Berm,
                _ => Surface::Rock,
            };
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
            z: if p[2].is_finite() {
                p[2]
            } else {
                terrain.height_at(p[0], p[1])
            },
            s,
            heading: 0.0,
            speed_limit: 0.0,
            half_width: c.half_width_m,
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
        let kmh = map
            .regions
            .at(p.x, p.y)
            .and_then(|r| r.speed_limit_kmh)
            .unwrap_or(c.speed_limit_kmh);
        p.speed_limit = kmh / 3.6;
    }
    let road = Route { points };
    let lanes: Vec<Lane> = lanes_of(&road, map.manifest.traffic_side).to_vec();
    World {
        terrain,
        road,
        lanes,
        junctions: Vec::new(),
        regions: map.regions.clone(),
        fixtures: Vec::new(),
        bays: Vec::new(),
        bay_error: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mineloop-map-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_generated_mine_written_and_read_back_is_the_same_mine() {
        let scn = Scenario::load("haul-road-short").expect("builtin");
        let generated = crate::world::generate(&scn, 11).expect("world");
        let dir = tmp("roundtrip");
        let manifest = write(&generated, "t", TrafficSide::Right, 1.8, &dir).expect("write");
        let map = read(&manifest).expect("read");
        let imported = world_of(&map);

        // Regions: the same ids, kinds and limits, vertices to the millimetre.
        let (a, b) = (generated.regions.all(), imported.regions.all());
        assert_eq!(a.len(), b.len());
        assert!(a.iter().any(|r| r.kind == RegionKind::Ramp));
        for (ra, rb) in a.iter().zip(b) {
            assert_eq!(
                (&ra.id, ra.kind, ra.speed_limit_kmh),
                (&rb.id, rb.kind, rb.speed_limit_kmh)
            );
            for (pa, pb) in ra.rings.iter().flatten().zip(rb.rings.iter().flatten()) {
                assert!((pa[0] - pb[0]).abs() <= 5e-4 && (pa[1] - pb[1]).abs() <= 5e-4);
            }
        }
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
            assert!(
                (p.speed_limit - q.speed_limit).abs() < 1e-9,
                "limit at s={}",
                p.s
            );
        }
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
        let again = tmp("roundtrip-again");
        write(&imported, "t", TrafficSide::Right, 1.8, &again).expect("write again");
        for f in ["dem.png", "map.toml"] {
            let (x, y) = (std::fs::read(dir.join(f)), std::fs::read(again.join(f)));
            assert!(x.expect("first") == y.expect("second"), "{f} differs");
        }
        let features = |d: &Path| -> Vec<Value> {
            let text = std::fs::read_to_string(d.join("regions.geojson")).expect("geojson");
            let v: Value = serde_json::from_str(&text).expect("json");
            let mut f = v["features"].as_array().expect("features").clone();
            f.pop();
            f
        };
        assert!(features(&dir) == features(&again), "the regions differ");
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&again);
    }

    #[test]
    fn a_scene_with_a_junction_is_not_exported_and_nothing_is_written() {
        let scn = Scenario::load("haul-road-junction").expect("builtin");
        let dir = tmp("junction");
        let e = export(&scn, scn.seed, &dir).expect_err("no lane graph in maps");
        assert!(e.to_string().contains("[junction]"), "{e}");
        assert!(!dir.exists(), "nothing written");
    }

    #[test]
    fn bad_map_files_name_the_file_and_the_field() {
        let scn = Scenario::load("haul-road-short").expect("builtin");
        let w = crate::world::generate(&scn, 3).expect("world");
        let dir = tmp("bad");
        let manifest = write(&w, "t", TrafficSide::Left, 1.8, &dir).expect("write");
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
        expect_err("\"windrow\" is not road_centreline or a region kind");
        let mut v: Value = serde_json::from_str(&geo).expect("json");
        v["features"].as_array_mut().expect("features").pop();
        std::fs::write(&geo_path, v.to_string()).expect("edit");
        expect_err("no LineString feature of kind road_centreline");
        std::fs::write(&geo_path, "{\"type\": \"Feature\"").expect("edit");
        expect_err("regions.geojson: not JSON");
        std::fs::write(&geo_path, &geo).expect("restore");
        read(&manifest).expect("restored map reads");
        // An 8-bit image is not a DEM.
        write_gray_png(&dir.join("dem.png"), (4, 4), png::BitDepth::Eight, &[0; 16]).expect("png");
        expect_err("dem.png: is Grayscale at Eight bits; a DEM is a 16-bit grayscale PNG");
        std::fs::write(&manifest, "format = \"mineloop-map/9\"").expect("edit");
        expect_err("missing field");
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
            west_m: 100.0,
            south_m: 200.0,
            resolution_m: 2.0,
            height_offset_m: -1.0,
            height_scale_m: 0.5,
        };
        let t = read_dem(&path, &spec).expect("dem");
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
        let path = export(&scn, 5, &dir).expect("export");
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
