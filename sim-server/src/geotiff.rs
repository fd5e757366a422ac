//! GeoTIFF elevation models: the DEM of a survey as GDAL and survey tools
//! write it (one band of integer or floating-point samples, in strips or
//! tiles, uncompressed, LZW or Deflate, with or without a predictor), its
//! placement read from the GeoTIFF tags, and a writer for the simulator's
//! own terrain. Only north-up grids with square pixels are read: a rotated
//! or sheared raster (a `ModelTransformationTag`, or ground control points)
//! is refused with the `gdalwarp` call that fixes it.

use std::fs::File;
use std::io::{BufReader, Cursor};
use std::path::Path;

use tiff::decoder::{Decoder, DecodingResult};
use tiff::encoder::{Compression, DeflateLevel, TiffEncoder, colortype};
use tiff::tags::Tag;

/// Where a grid lies: its first column's and first (northern) row's pixel
/// centres and its pixel size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Georef {
    /// x of the first column's centre (m).
    pub west_m: f64,
    /// y of the first row's centre (m): row 0 is the north edge.
    pub north_m: f64,
    /// Pixel size along x and y (m).
    pub resolution_m: f64,
}

/// A GeoTIFF opened, its header read and checked.
pub struct Dem {
    decoder: Decoder<BufReader<File>>,
    /// Columns and rows.
    pub size: (usize, usize),
    /// The placement from the GeoTIFF tags, where the file has them.
    pub georef: Option<Georef>,
    /// The GDAL no-data value, where the file has one.
    pub nodata: Option<f64>,
    /// What its GeoKeys say of its coordinate reference system.
    pub crs: Crs,
}

/// A GeoTIFF's coordinate reference system, as far as MineLoop reads it: a
/// projected CRS in metres (a geographic one, in degrees, or one in feet is
/// refused when the file is opened).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Crs {
    /// The EPSG code of the projected CRS (`ProjectedCSTypeGeoKey`), where
    /// the file names one rather than a user-defined CRS.
    pub epsg: Option<u16>,
    /// Metres per unit of the heights (`VerticalUnitsGeoKey`), where the
    /// file says they are not metres.
    pub vertical_unit_m: Option<f64>,
}

/// `GTRasterTypeGeoKey` and its `RasterPixelIsPoint` value.
const GT_RASTER_TYPE: u16 = 1025;
const PIXEL_IS_POINT: u16 = 2;
/// `GTModelTypeGeoKey` and its values for a geographic and a geocentric
/// model (1 is projected).
const GT_MODEL_TYPE: u16 = 1024;
const MODEL_GEOGRAPHIC: u16 = 2;
const MODEL_GEOCENTRIC: u16 = 3;
/// `GeographicTypeGeoKey`, `ProjectedCSTypeGeoKey`, `ProjLinearUnitsGeoKey`
/// and `VerticalUnitsGeoKey`.
const GEOGRAPHIC_TYPE: u16 = 2048;
const PROJECTED_CS_TYPE: u16 = 3072;
const PROJ_LINEAR_UNITS: u16 = 3076;
const VERTICAL_UNITS: u16 = 4099;
/// A GeoKey's "user-defined" value.
const USER_DEFINED: u16 = 32767;
/// EPSG unit codes: the metre, the international foot, the US survey foot.
const UNIT_METRE: u16 = 9001;
const UNIT_FOOT: u16 = 9002;
const UNIT_US_FOOT: u16 = 9003;

fn err(what: &str) -> impl Fn(tiff::TiffError) -> String + '_ {
    move |e| format!("{what}: {e}")
}

impl Dem {
    /// Opens `path` and reads its header: one band, 2 to `max_side` pixels
    /// a side, north up.
    pub fn open(path: &Path, max_side: usize) -> Result<Dem, String> {
        let f = File::open(path).map_err(|e| format!("cannot read: {e}"))?;
        let mut dec = Decoder::new(BufReader::new(f)).map_err(err("not a TIFF"))?;
        let ct = dec.colortype().map_err(err("not a TIFF image"))?;
        if !matches!(ct, tiff::ColorType::Gray(_)) {
            return Err(format!(
                "has {ct:?} pixels; a DEM has one band of heights (gdal_translate -b 1 picks one)"
            ));
        }
        let (w, h) = dec.dimensions().map_err(err("has no size"))?;
        let (w, h) = (w as usize, h as usize);
        if w < 2 || h < 2 || w.max(h) > max_side {
            return Err(format!(
                "is {w} x {h}; a DEM is 2 to {max_side} pixels a side"
            ));
        }
        let keys = geokeys(&mut dec)?;
        let crs = crs(&keys)?;
        let georef = georef(&mut dec, &keys)?;
        let nodata = match dec.find_tag(Tag::GdalNodata).map_err(err("GDAL_NODATA"))? {
            None => None,
            Some(v) => {
                let s = v.into_string().map_err(err("GDAL_NODATA"))?;
                let s = s.trim_matches(|c: char| c == '\0' || c.is_whitespace());
                Some(
                    s.parse::<f64>()
                        .map_err(|_| format!("GDAL_NODATA {s:?} is not a number"))?,
                )
            }
        };
        Ok(Dem {
            crs,
            decoder: dec,
            size: (w, h),
            georef,
            nodata,
        })
    }

    /// The samples, row 0 (north) first, as numbers; `NaN` where a sample
    /// is the no-data value or not finite.
    pub fn samples(mut self) -> Result<Vec<f64>, String> {
        fn all<T: Copy>(v: Vec<T>, f: impl Fn(T) -> f64) -> Vec<f64> {
            v.into_iter().map(f).collect()
        }
        let img = self.decoder.read_image().map_err(err("cannot decode"))?;
        let mut v = match img {
            DecodingResult::U8(v) => all(v, f64::from),
            DecodingResult::U16(v) => all(v, f64::from),
            DecodingResult::U32(v) => all(v, f64::from),
            DecodingResult::U64(v) => all(v, |x| x as f64),
            DecodingResult::I8(v) => all(v, f64::from),
            DecodingResult::I16(v) => all(v, f64::from),
            DecodingResult::I32(v) => all(v, f64::from),
            DecodingResult::I64(v) => all(v, |x| x as f64),
            DecodingResult::F16(v) => all(v, f64::from),
            DecodingResult::F32(v) => all(v, f64::from),
            DecodingResult::F64(v) => v,
        };
        if v.len() != self.size.0 * self.size.1 {
            return Err(format!(
                "decoded {} samples for {} x {} pixels",
                v.len(),
                self.size.0,
                self.size.1
            ));
        }
        for s in &mut v {
            if !s.is_finite() || self.nodata.is_some_and(|n| *s == n) {
                *s = f64::NAN;
            }
        }
        Ok(v)
    }
}

/// The placement from `ModelPixelScaleTag` and `ModelTiepointTag`, with the
/// pixel-is-area or pixel-is-point convention of `GTRasterTypeGeoKey`.
fn georef(dec: &mut Decoder<BufReader<File>>, keys: &GeoKeys) -> Result<Option<Georef>, String> {
    if dec
        .find_tag(Tag::ModelTransformationTag)
        .map_err(err("ModelTransformationTag"))?
        .is_some()
    {
        return Err(
            "is placed by an affine transformation (ModelTransformationTag), so it may be rotated: \
             make it north up with square pixels first, e.g. gdalwarp -r bilinear in.tif out.tif"
                .into(),
        );
    }
    let scale = dec
        .find_tag(Tag::ModelPixelScaleTag)
        .map_err(err("ModelPixelScaleTag"))?;
    let tie = dec
        .find_tag(Tag::ModelTiepointTag)
        .map_err(err("ModelTiepointTag"))?;
    let (scale, tie) = match (scale, tie) {
        (None, None) => return Ok(None),
        (Some(s), Some(t)) => (
            s.into_f64_vec().map_err(err("ModelPixelScaleTag"))?,
            t.into_f64_vec().map_err(err("ModelTiepointTag"))?,
        ),
        _ => {
            return Err(
                "has only one of ModelPixelScaleTag and ModelTiepointTag; a north-up GeoTIFF has both"
                    .into(),
            );
        }
    };
    if scale.len() < 2 || tie.len() < 6 || !tie.len().is_multiple_of(6) {
        return Err(format!(
            "has {} pixel scale values and {} tiepoint values; expected 3 and 6",
            scale.len(),
            tie.len()
        ));
    }
    if tie.len() > 6 {
        return Err(format!(
            "has {} tiepoints (ground control points), not a grid: warp it first, e.g. gdalwarp -r bilinear in.tif out.tif",
            tie.len() / 6
        ));
    }
    let (sx, sy) = (scale[0], scale[1]);
    if !(sx.is_finite() && sx > 0.0 && sy.is_finite() && sy > 0.0) {
        return Err(format!(
            "has pixel scale {sx} x {sy}; both must be positive"
        ));
    }
    if (sx - sy).abs() > 1e-9 * sx.max(sy) {
        return Err(format!(
            "has {sx} x {sy} m pixels; MineLoop needs square pixels: resample, e.g. gdalwarp -tr {sx} {sx} -r bilinear in.tif out.tif"
        ));
    }
    let point = keys.get(GT_RASTER_TYPE) == Some(PIXEL_IS_POINT);
    // A tiepoint ties raster position (i, j) to (x, y). Under pixel-is-area
    // (the default) pixel (0, 0) spans raster [0, 1) and its centre is at
    // 0.5; under pixel-is-point its centre is at 0.
    let centre = if point { 0.0 } else { 0.5 };
    let (i, j, x, y) = (tie[0], tie[1], tie[3], tie[4]);
    if ![i, j, x, y].iter().all(|v| v.is_finite()) {
        return Err("has a tiepoint that is not a number".into());
    }
    Ok(Some(Georef {
        west_m: x + (centre - i) * sx,
        north_m: y - (centre - j) * sy,
        resolution_m: sx,
    }))
}

/// The short values of a GeoKey directory (those held in the directory
/// itself), by key.
struct GeoKeys(Vec<(u16, u16)>);

impl GeoKeys {
    fn get(&self, key: u16) -> Option<u16> {
        self.0.iter().find(|k| k.0 == key).map(|k| k.1)
    }
}

/// The GeoKey directory's inline values; none without a directory.
fn geokeys(dec: &mut Decoder<BufReader<File>>) -> Result<GeoKeys, String> {
    let Some(dir) = dec
        .find_tag(Tag::GeoKeyDirectoryTag)
        .map_err(err("GeoKeyDirectoryTag"))?
    else {
        return Ok(GeoKeys(Vec::new()));
    };
    let dir = dir.into_u16_vec().map_err(err("GeoKeyDirectoryTag"))?;
    // Header (version, revision, minor, count), then count entries of
    // (key, location, count, value); location 0 holds the value inline.
    Ok(GeoKeys(
        dir.get(4..)
            .unwrap_or_default()
            .chunks_exact(4)
            .filter(|k| k[1] == 0)
            .map(|k| (k[0], k[3]))
            .collect(),
    ))
}

/// The CRS the GeoKeys describe; refuses one whose coordinates are not
/// metres (longitude and latitude, geocentric, feet), with the `gdalwarp`
/// call that fixes it.
fn crs(keys: &GeoKeys) -> Result<Crs, String> {
    let reproject = "MineLoop needs a projected CRS in metres: reproject it, e.g. \
                     gdalwarp -t_srs EPSG:32750 -r bilinear in.tif out.tif with the site's UTM zone";
    let model = keys.get(GT_MODEL_TYPE);
    let projected = keys.get(PROJECTED_CS_TYPE);
    if model == Some(MODEL_GEOGRAPHIC)
        || (model.is_none() && projected.is_none() && keys.get(GEOGRAPHIC_TYPE).is_some())
    {
        let code = keys
            .get(GEOGRAPHIC_TYPE)
            .filter(|&c| c != USER_DEFINED)
            .map_or(String::new(), |c| format!(", EPSG:{c}"));
        return Err(format!(
            "is in geographic coordinates (longitude and latitude in degrees{code}); {reproject}"
        ));
    }
    if model == Some(MODEL_GEOCENTRIC) {
        return Err(format!("is in geocentric coordinates; {reproject}"));
    }
    if let Some(unit) = keys.get(PROJ_LINEAR_UNITS).filter(|&u| u != UNIT_METRE) {
        let name = match unit {
            UNIT_FOOT => "feet".to_string(),
            UNIT_US_FOOT => "US survey feet".to_string(),
            u => format!("unit EPSG:{u}"),
        };
        return Err(format!(
            "has its coordinates in {name} (ProjLinearUnitsGeoKey {unit}); {reproject}"
        ));
    }
    let vertical_unit_m = match keys.get(VERTICAL_UNITS) {
        None | Some(UNIT_METRE) | Some(USER_DEFINED) => None,
        Some(UNIT_FOOT) => Some(0.3048),
        Some(UNIT_US_FOOT) => Some(1200.0 / 3937.0),
        Some(u) => {
            return Err(format!(
                "has its heights in unit EPSG:{u} (VerticalUnitsGeoKey); MineLoop reads metres or feet"
            ));
        }
    };
    Ok(Crs {
        epsg: projected.filter(|&c| c != USER_DEFINED),
        vertical_unit_m,
    })
}

/// Writes a single-band float32 GeoTIFF of heights, row 0 (north) first,
/// Deflate-compressed, pixel-is-area, in the projected CRS `epsg` or, with
/// none, a user-defined metric projected frame (MineLoop's local frame;
/// GDAL and QGIS read its placement).
pub fn write(
    path: &Path,
    size: (usize, usize),
    heights: &[f32],
    at: Georef,
    epsg: Option<u16>,
) -> Result<(), String> {
    let (w, h) = size;
    if heights.len() != w * h {
        return Err(format!("{} heights for {w} x {h} pixels", heights.len()));
    }
    // Encoded in memory and written at once, so a failed write is reported
    // (an encoder's buffered file would flush on drop, silently).
    let mut buf = Cursor::new(Vec::new());
    let e = err("cannot write");
    let mut enc = TiffEncoder::new(&mut buf)
        .map_err(&e)?
        .with_compression(Compression::Deflate(DeflateLevel::Balanced));
    let mut img = enc
        .new_image::<colortype::Gray32Float>(w as u32, h as u32)
        .map_err(&e)?;
    let r = at.resolution_m;
    let d = img.encoder();
    d.write_tag(Tag::ModelPixelScaleTag, &[r, r, 0.0][..])
        .map_err(&e)?;
    d.write_tag(
        Tag::ModelTiepointTag,
        &[
            0.0,
            0.0,
            0.0,
            at.west_m - r / 2.0,
            at.north_m + r / 2.0,
            0.0,
        ][..],
    )
    .map_err(&e)?;
    let citation = if epsg.is_some() {
        "MineLoop map (metres)|"
    } else {
        "MineLoop local frame (metres)|"
    };
    #[rustfmt::skip]
    let keys: [u16; 24] = [
        1, 1, 0, 5,
        1024, 0, 1, 1,                                // GTModelType: projected
        1025, 0, 1, 1,                                // GTRasterType: pixel is area
        1026, 34737, citation.len() as u16, 0,        // GTCitation
        3072, 0, 1, epsg.unwrap_or(USER_DEFINED),     // ProjectedCSType
        3076, 0, 1, 9001,                             // ProjLinearUnits: metre
    ];
    d.write_tag(Tag::GeoKeyDirectoryTag, &keys[..])
        .map_err(&e)?;
    d.write_tag(Tag::GeoAsciiParamsTag, citation).map_err(&e)?;
    img.write_data(heights).map_err(&e)?;
    std::fs::write(path, buf.into_inner()).map_err(|e| format!("cannot write: {e}"))
}

/// For tests that need GeoKeys [`write`] does not write: a float32
/// GeoTIFF of `heights` (row 0 north), the north-west corner of its pixel
/// (0, 0) at `corner`, `res` m pixels, and these inline GeoKeys (key, value
/// pairs). Panics where it cannot write.
#[cfg(test)]
pub(crate) fn write_with_keys(
    path: &Path,
    size: (usize, usize),
    heights: &[f32],
    corner: [f64; 2],
    res: f64,
    keys: &[(u16, u16)],
) {
    let mut dir = vec![1u16, 1, 0, keys.len() as u16];
    for &(k, v) in keys {
        dir.extend([k, 0, 1, v]);
    }
    let mut buf = Cursor::new(Vec::new());
    let mut enc = TiffEncoder::new(&mut buf).expect("enc");
    let mut img = enc
        .new_image::<colortype::Gray32Float>(size.0 as u32, size.1 as u32)
        .expect("img");
    let d = img.encoder();
    d.write_tag(Tag::ModelPixelScaleTag, &[res, res, 0.0][..])
        .expect("tag");
    d.write_tag(
        Tag::ModelTiepointTag,
        &[0.0, 0.0, 0.0, corner[0], corner[1], 0.0][..],
    )
    .expect("tag");
    d.write_tag(Tag::GeoKeyDirectoryTag, &dir[..]).expect("tag");
    img.write_data(heights).expect("data");
    std::fs::write(path, buf.into_inner()).expect("write");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("mineloop-geotiff-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("tmp");
        d.join(name)
    }

    #[test]
    fn written_heights_and_placement_read_back_exactly() {
        let at = Georef {
            west_m: -350.0,
            north_m: 349.5,
            resolution_m: 0.5,
        };
        let heights: Vec<f32> = (0..12).map(|i| i as f32 * 0.37 - 2.0).collect();
        let p = tmp("round.tif");
        write(&p, (4, 3), &heights, at, None).expect("write");
        let dem = Dem::open(&p, 4097).expect("open");
        assert_eq!(dem.size, (4, 3));
        assert_eq!(dem.georef, Some(at));
        assert_eq!(dem.nodata, None);
        assert_eq!(dem.crs, Crs::default());
        let back = dem.samples().expect("samples");
        let want: Vec<f64> = heights.iter().map(|&h| h as f64).collect();
        assert_eq!(back, want);
        // With a CRS, it reads back.
        write(&p, (4, 3), &heights, at, Some(32750)).expect("write");
        assert_eq!(Dem::open(&p, 4097).expect("open").crs.epsg, Some(32750));
    }

    /// A 2 x 2 float GeoTIFF placed at 1 m pixels with these GeoKeys (key,
    /// value pairs), opened.
    fn with_keys(name: &str, keys: &[(u16, u16)]) -> Result<Dem, String> {
        let p = tmp(name);
        write_with_keys(&p, (2, 2), &[0f32; 4], [500_000.0, 7_000_000.0], 1.0, keys);
        Dem::open(&p, 4097)
    }

    #[test]
    fn a_projected_crs_is_read_and_degrees_and_feet_are_refused_with_the_fix() {
        // UTM zone 50 S in metres, heights in feet, as GDAL writes them.
        let dem = with_keys(
            "utm.tif",
            &[(1024, 1), (3072, 32750), (3076, 9001), (4099, 9002)],
        )
        .expect("a UTM DEM opens");
        assert_eq!(dem.crs.epsg, Some(32750));
        assert_eq!(dem.crs.vertical_unit_m, Some(0.3048));
        let user = with_keys("user.tif", &[(1024, 1), (3072, 32767)]).expect("opens");
        assert_eq!(user.crs, Crs::default());
        let e = with_keys("wgs84.tif", &[(1024, 2), (2048, 4326)])
            .err()
            .expect("refused");
        assert!(
            e.contains("longitude and latitude")
                && e.contains("EPSG:4326")
                && e.contains("gdalwarp -t_srs"),
            "{e}"
        );
        // A geographic CRS without the model type.
        let e = with_keys("gcs.tif", &[(2048, 4283)])
            .err()
            .expect("refused");
        assert!(e.contains("EPSG:4283"), "{e}");
        let e = with_keys("feet.tif", &[(1024, 1), (3072, 2230), (3076, 9003)])
            .err()
            .expect("refused");
        assert!(
            e.contains("US survey feet") && e.contains("gdalwarp"),
            "{e}"
        );
        let e = with_keys("geocentric.tif", &[(1024, 3)])
            .err()
            .expect("refused");
        assert!(e.contains("geocentric"), "{e}");
        let e = with_keys("fathoms.tif", &[(1024, 1), (4099, 9014)])
            .err()
            .expect("refused");
        assert!(
            e.contains("EPSG:9014") && e.contains("VerticalUnitsGeoKey"),
            "{e}"
        );
    }

    /// A GeoTIFF as GDAL writes `-ot Int16 -a_nodata -32768 -co
    /// TILED=YES` with `AREA_OR_POINT=Point`: the tiepoint is pixel (0, 0)'s
    /// centre.
    #[test]
    fn pixel_is_point_tiles_and_nodata_are_read() {
        let p = tmp("point.tif");
        let mut buf = Cursor::new(Vec::new());
        let mut enc = TiffEncoder::new(&mut buf)
            .expect("enc")
            .with_compression(Compression::Lzw);
        let mut img = enc.new_image::<colortype::GrayI16>(3, 2).expect("img");
        let d = img.encoder();
        d.write_tag(Tag::ModelPixelScaleTag, &[2.0, 2.0, 0.0][..])
            .expect("tag");
        d.write_tag(
            Tag::ModelTiepointTag,
            &[0.0, 0.0, 0.0, 500.0, 9000.0, 0.0][..],
        )
        .expect("tag");
        d.write_tag(Tag::GeoKeyDirectoryTag, &[1u16, 1, 0, 1, 1025, 0, 1, 2][..])
            .expect("tag");
        d.write_tag(Tag::GdalNodata, "-32768").expect("tag");
        img.write_data(&[10i16, 11, -32768, 13, 14, 15])
            .expect("data");
        std::fs::write(&p, buf.into_inner()).expect("write");
        let dem = Dem::open(&p, 4097).expect("open");
        assert_eq!(
            dem.georef,
            Some(Georef {
                west_m: 500.0,
                north_m: 9000.0,
                resolution_m: 2.0
            })
        );
        assert_eq!(dem.nodata, Some(-32768.0));
        let s = dem.samples().expect("samples");
        assert_eq!(&s[..2], &[10.0, 11.0]);
        assert!(s[2].is_nan(), "{s:?}");
        assert_eq!(&s[3..], &[13.0, 14.0, 15.0]);
    }

    #[test]
    fn rgb_rotated_and_rectangular_pixel_tiffs_are_refused_with_the_reason() {
        let p = tmp("rgb.tif");
        let mut buf = Cursor::new(Vec::new());
        TiffEncoder::new(&mut buf)
            .expect("enc")
            .write_image::<colortype::RGB8>(2, 2, &[0u8; 12])
            .expect("rgb");
        std::fs::write(&p, buf.into_inner()).expect("write");
        let e = Dem::open(&p, 4097).err().expect("refused");
        assert!(e.contains("a DEM has one band"), "{e}");

        let with = |name: &str, tag: Tag, v: &[f64]| {
            let p = tmp(name);
            let mut buf = Cursor::new(Vec::new());
            let mut enc = TiffEncoder::new(&mut buf).expect("enc");
            let mut img = enc.new_image::<colortype::Gray32Float>(2, 2).expect("img");
            img.encoder().write_tag(tag, v).expect("tag");
            if tag == Tag::ModelPixelScaleTag {
                img.encoder()
                    .write_tag(Tag::ModelTiepointTag, &[0.0; 6][..])
                    .expect("tag");
            }
            img.write_data(&[0f32; 4]).expect("data");
            std::fs::write(&p, buf.into_inner()).expect("write");
            Dem::open(&p, 4097).err().expect("refused")
        };
        let e = with("rot.tif", Tag::ModelTransformationTag, &[0.0; 16]);
        assert!(
            e.contains("ModelTransformationTag") && e.contains("gdalwarp"),
            "{e}"
        );
        let e = with("rect.tif", Tag::ModelPixelScaleTag, &[1.0, 2.0, 0.0]);
        assert!(e.contains("1 x 2 m pixels") && e.contains("-tr 1 1"), "{e}");
        let e = with("half.tif", Tag::ModelTiepointTag, &[0.0; 6]);
        assert!(e.contains("only one of"), "{e}");
        assert!(
            Dem::open(&tmp("missing.tif"), 4097)
                .err()
                .expect("refused")
                .contains("cannot read")
        );
    }
}
