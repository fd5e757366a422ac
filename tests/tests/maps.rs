//! Maps as a user handles them: `mineloop scene export` writes the shipped
//! example byte for byte, the expert drives the example map closed loop to
//! the goal, a work zone drawn into the map's GeoJSON closes the road,
//! GeoTIFF DEMs go both ways between MineLoop and GDAL, and a survey in UTM
//! coordinates is driven like the map at the origin.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use mineloop_tests::python::{python, repo_root};
use mineloop_tests::{Run, bin, infraction_kinds, score_log, stdout_of_success, unique_session};

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-server/maps/haul-road-short")
}

fn mineloop(args: &[&str]) -> String {
    let out = Command::new(bin("mineloop"))
        .args(args)
        .output()
        .expect("mineloop runs");
    stdout_of_success(&out)
}

/// Runs the expert closed loop on the shipped map's scenario at `scenario`
/// (32 LiDAR columns) and checks that it reaches the goal on that map with
/// a Driving Score of 100; returns the finished run.
fn expert_drives_to_the_goal(name: &str, scenario: &Path) -> Run {
    let scenario = scenario.display().to_string();
    let (run, report) = Run::expert_completes_with(name, &scenario, &["--lidar-columns", "32"]);
    assert!(report.contains("haul-road-short-map"), "{report}");
    run
}

#[test]
fn the_shipped_map_is_what_export_writes_and_the_expert_drives_it_to_the_goal() {
    let dir = std::env::temp_dir().join(unique_session("map-export"));
    let out = mineloop(&[
        "scene",
        "export",
        "--scenario",
        "haul-road-short",
        "--out",
        &dir.display().to_string(),
    ]);
    assert!(out.contains("mineloop run --scenario"), "{out}");
    for f in ["map.toml", "dem.png", "regions.geojson"] {
        let a = std::fs::read(dir.join(f)).expect("written");
        let b = std::fs::read(shipped().join(f)).expect("shipped");
        assert!(
            a == b,
            "{f} differs from sim-server/maps/haul-road-short: regenerate it with \
             `mineloop scene export --scenario haul-road-short --out sim-server/maps/haul-road-short`"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);

    let run = expert_drives_to_the_goal("map-expert", &shipped().join("scenario.toml"));
    // The logged scenario names the map by its absolute path, so the log's
    // scene can be drawn from anywhere.
    let png = run.scratch("scene.png");
    let out = Command::new(bin("mineloop"))
        .current_dir("/")
        .args([
            "scene",
            "render",
            "--log",
            &run.log.display().to_string(),
            "--out",
            &png.display().to_string(),
        ])
        .output()
        .expect("render");
    let out = stdout_of_success(&out);
    assert!(out.contains("haul-road-short-map"), "{out}");
    assert!(std::fs::metadata(&png).expect("png").len() > 10_000);
}

fn check_geotiff(args: &[&Path]) -> String {
    let out = Command::new(python())
        .arg(repo_root().join("python/tests/check_geotiff.py"))
        .args(args)
        .output()
        .expect("run check_geotiff.py");
    stdout_of_success(&out)
}

#[test]
fn gdal_reads_an_exported_geotiff_and_a_survey_gdal_wrote_is_read_where_it_lies() {
    let root = std::env::temp_dir().join(unique_session("geotiff"));
    let (tif, survey, again) = (root.join("tif"), root.join("survey"), root.join("again"));
    mineloop(&[
        "scene",
        "export",
        "--scenario",
        "haul-road-short",
        "--dem-format",
        "geotiff",
        "--out",
        &tif.display().to_string(),
    ]);
    let out = check_geotiff(&[Path::new("survey"), &shipped(), &tif, &survey]);
    assert!(
        out.contains("GDAL reads dem.tif: 701 x 701 pixels"),
        "{out}"
    );
    // MineLoop builds the survey's world (saying what it filled in) and
    // writes it out again as a PNG map, which must be the shipped mine.
    let scenario = survey.join("scenario.toml");
    let o = Command::new(bin("mineloop"))
        .args(["scene", "export", "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(&again)
        .output()
        .expect("mineloop runs");
    let stderr = String::from_utf8_lossy(&o.stderr).to_string();
    stdout_of_success(&o);
    assert!(
        stderr.contains("survey.tif: 16 of 491401 pixels have no data"),
        "{stderr}"
    );
    let out = check_geotiff(&[Path::new("compare"), &shipped(), &again]);
    assert!(
        out.contains("MineLoop read the survey where it lies"),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// The shipped map as a survey arrives from a GIS in UTM zone 50 S
/// (EPSG:32750): GDAL's GeoTIFF 500 km east and 7000 km north, the regions
/// saved with their `crs`. The simulator works about a local origin (in
/// those coordinates an `f32` keeps only half a metre), so the expert
/// drives it to the goal as it drives the map at the origin.
#[test]
fn a_survey_gdal_placed_in_utm_is_driven_to_the_goal() {
    let root = std::env::temp_dir().join(unique_session("utm"));
    let out = check_geotiff(&[Path::new("utm"), &shipped(), &root]);
    assert!(
        out.contains("EPSG:32750 at 499649.5 E, 7000350.5 N"),
        "{out}"
    );
    expert_drives_to_the_goal("utm-expert", &root.join("scenario.toml"));
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_work_zone_drawn_into_the_map_closes_the_road() {
    let dir = std::env::temp_dir().join(unique_session("map-works"));
    std::fs::create_dir_all(&dir).expect("dir");
    for f in ["map.toml", "dem.png", "scenario.toml"] {
        std::fs::copy(shipped().join(f), dir.join(f)).expect("copy");
    }
    // A work zone across the whole road from 120 m to 200 m along it.
    let text = std::fs::read_to_string(shipped().join("regions.geojson")).expect("geojson");
    let mut geo: serde_json::Value = serde_json::from_str(&text).expect("json");
    let features = geo["features"].as_array_mut().expect("features");
    let line: Vec<[f64; 2]> = features
        .iter()
        .find(|f| f["properties"]["kind"] == "road_centreline")
        .and_then(|f| f["geometry"]["coordinates"].as_array())
        .expect("centreline")
        .iter()
        .map(|p| [p[0].as_f64().expect("x"), p[1].as_f64().expect("y")])
        .collect();
    let stretch = &line[120..200];
    let side = |sign: f64| -> Vec<[f64; 2]> {
        stretch
            .windows(2)
            .map(|w| {
                let h = (w[1][1] - w[0][1]).atan2(w[1][0] - w[0][0]);
                [
                    w[0][0] - sign * 20.0 * h.sin(),
                    w[0][1] + sign * 20.0 * h.cos(),
                ]
            })
            .collect()
    };
    let mut ring = side(1.0);
    ring.extend(side(-1.0).into_iter().rev());
    ring.push(ring[0]);
    features.push(serde_json::json!({
        "type": "Feature",
        "properties": {"id": "works-1", "kind": "work_zone"},
        "geometry": {"type": "Polygon", "coordinates": [ring]},
    }));
    std::fs::write(dir.join("regions.geojson"), geo.to_string()).expect("write");

    let render = dir.join("works.png");
    let scenario = dir.join("scenario.toml").display().to_string();
    mineloop(&[
        "scene",
        "render",
        "--scenario",
        &scenario,
        "--out",
        &render.display().to_string(),
    ]);
    // The route follower does not look for work zones: it drives in, and
    // the episode ends off-road inside the zone.
    let mut run = Run::start("map-works-run", &["--scenario", &scenario, "--no-lidar"]);
    let report = run.finish(Duration::from_secs(300));
    assert!(report.contains("termination       off_road"), "{report}");
    let s = score_log(&run.log);
    let rc = s["route_completion"].as_f64().expect("route_completion");
    assert!((20.0..50.0).contains(&rc), "stopped in the zone: {s}");
    let detail = s["infractions"][0]["detail"].as_str().unwrap_or_default();
    assert!(detail.contains("entered work_zone works-1 (closed)"), "{s}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The default scenario with a 60 m work zone closing the ego's lane.
fn work_zone_scenario(dir: &Path) -> String {
    let base =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-server/scenarios/haul-road-short.toml");
    let text = std::fs::read_to_string(base).expect("scenario");
    // Light oncoming traffic, as on the benchmark's work-zone routes: the
    // detour needs a long gap in it.
    let text = text
        .replace("name = \"haul-road-short\"", "name = \"works-ahead\"")
        .replace("oncoming_per_km = 4.0", "oncoming_per_km = 1.5")
        .replace("time_limit_s = 120.0", "time_limit_s = 300.0")
        + "\n[[work_zone]]\ns_m = 200.0\nlength_m = 60.0\n";
    std::fs::create_dir_all(dir).expect("dir");
    let path = dir.join("works.toml");
    std::fs::write(&path, text).expect("write");
    path.display().to_string()
}

#[test]
fn the_expert_detours_round_a_work_zone_and_the_route_follower_hits_its_cones() {
    let dir = std::env::temp_dir().join(unique_session("works"));
    let scenario = work_zone_scenario(&dir);
    let run = Run::expert_completes("works-expert", &scenario);
    // The cones are ground truth like any obstacle.
    let cones = mineloop_recorder::read_messages(&run.log)
        .expect("log")
        .iter()
        .filter(|m| m.topic == "/gt/agents")
        .take(1)
        .map(|m| {
            let a: mineloop_protocol::v1::AgentStates =
                mineloop_protocol::decode(&m.data).expect("agents");
            a.agents
                .iter()
                .filter(|a| a.kind() == mineloop_protocol::v1::AgentKind::Cone)
                .count()
        })
        .sum::<usize>();
    assert!(cones > 20, "{cones} cones in gt/agents");

    let mut blind = Run::start("works-blind", &["--scenario", &scenario, "--no-lidar"]);
    let report = blind.finish(Duration::from_secs(300));
    assert!(report.contains("termination       collision"), "{report}");
    let s = score_log(&blind.log);
    assert!(
        infraction_kinds(&s).contains(&"collision-static".into()),
        "{s}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
