//! The dataset as a user makes it: `mineloop collect` records two scenes
//! with the privileged expert (with `--sensors`: a light LiDAR and two small
//! cameras, one JPEG and one raw; occupancy on), `mineloop export` converts the logs into the
//! nuScenes format and the planning arrays, and the official nuScenes
//! devkit (installed from PyPI into its own venv) loads and walks the
//! result. The round trip keeps every keyframe, and a row's future
//! occupancy is exactly the later keyframe's grid in the log.

use std::path::{Path, PathBuf};
use std::process::Command;

use mineloop_protocol::decode;
use mineloop_protocol::foxglove::VoxelGrid;
use mineloop_protocol::v1::FrameBundle;
use mineloop_tests::{bin, stdout_of_success as ok, unique_session};

const CAMERAS: &str = r#"
[[camera]]
id = "cam_front"
mount_xyz = [9.4, 0.0, 4.5]
mount_rpy_deg = [0.0, 0.0, 0.0]
width = 96
height = 54
hfov_deg = 70.0
rate_hz = 2.0
format = "jpeg"

[[camera]]
id = "cam_back"
mount_xyz = [-6.0, 0.0, 4.5]
mount_rpy_deg = [0.0, 0.0, 180.0]
width = 96
height = 54
hfov_deg = 70.0
rate_hz = 2.0
format = "rgb8"
"#;

/// The default scenario with a light LiDAR, a copy with two small cameras
/// too (for `collect --sensors`), and a route set of two short val scenes
/// on the first (one with a boulder to pass).
fn routes(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-server/scenarios/haul-road-short.toml"),
    )
    .expect("scenario")
    .replace("beams = 128", "beams = 16")
    .replace("columns = 256", "columns = 128");
    let base = dir.join("base.toml");
    std::fs::write(&base, &text).expect("write base");
    std::fs::write(dir.join("sensors.toml"), text + CAMERAS).expect("write sensors");
    let mut r = String::from("version = \"dataset-test\"\n");
    for (i, obstacle) in ["none", "boulder"].iter().enumerate() {
        r.push_str(&format!(
            r#"
[[route]]
id = "val-test-{i}"
split = "val"
task = "{}"
base = "{}"
seed = {}
weather = "{}"
length_m = 150.0
oncoming_per_km = 4.0
same_direction_per_km = 0.0
obstacle = "{obstacle}"
obstacle_at = 0.6
time_limit_s = 60.0
"#,
            if i == 0 {
                "haul-road"
            } else {
                "obstacle-boulder"
            },
            base.display(),
            60 + i,
            if i == 0 { "clear" } else { "fog:0.4" },
        ));
    }
    let p = dir.join("routes.toml");
    std::fs::write(&p, r).expect("write routes");
    p
}

fn mineloop(args: &[&str]) -> std::process::Output {
    Command::new(bin("mineloop"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("mineloop")
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(
        &std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .expect("JSON")
}

/// The data of a `.npy` file (after its header) and its header text.
fn npy(path: &Path) -> (String, Vec<u8>) {
    let bytes = std::fs::read(path).expect("npy");
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = String::from_utf8_lossy(&bytes[10..10 + len]).into_owned();
    (header, bytes[10 + len..].to_vec())
}

#[test]
fn collected_logs_export_to_a_dataset_the_nuscenes_devkit_loads() {
    let name = unique_session("dataset");
    let dir = std::env::temp_dir().join(&name);
    std::fs::create_dir_all(&dir).expect("scratch");
    let routes = routes(&dir);
    let data = dir.join("data");
    let ds = dir.join("ds");
    ok(&mineloop(&[
        "collect",
        "--split",
        "val",
        "--no-progress",
        "--routes",
        &routes.display().to_string(),
        "--sensors",
        &dir.join("sensors.toml").display().to_string(),
        "--out",
        &data.display().to_string(),
    ]));
    let collection = json(&data.join("collection.json"));
    let scenes = collection["scenes"].as_array().expect("scenes").clone();
    assert_eq!(scenes.len(), 2);

    for format in ["nuscenes", "planning"] {
        let out = ok(&mineloop(&[
            "export",
            "--format",
            format,
            "--logs",
            &data.display().to_string(),
            "--out",
            &ds.display().to_string(),
            "--name",
            "test",
            "--no-progress",
        ]));
        assert!(out.contains("scenes            2"), "{out}");
    }

    // Every keyframe of every log is a sample, in order, and a row.
    let v = ds.join("v1.0-test");
    let samples = json(&v.join("sample.json"));
    let samples = samples.as_array().expect("samples");
    let mut keyframes = 0;
    let mut grids: Vec<VoxelGrid> = Vec::new();
    for s in &scenes {
        let log = PathBuf::from(s["log"].as_str().expect("log"));
        for m in mineloop_recorder::read_messages(&log).expect("log") {
            if m.topic == "/sim/bundle" && decode::<FrameBundle>(&m.data).expect("bundle").keyframe
            {
                keyframes += 1;
            }
            if m.topic == "/gt/occupancy" {
                grids.push(decode(&m.data).expect("grid"));
            }
        }
    }
    assert!(keyframes > 20, "{keyframes} keyframes");
    assert_eq!(samples.len(), keyframes);
    assert_eq!(grids.len(), keyframes, "one grid a keyframe");
    let sd = json(&v.join("sample_data.json"));
    let sd = sd.as_array().expect("sample_data");
    for r in sd {
        assert!(
            ds.join(r["filename"].as_str().expect("filename")).is_file(),
            "{r}"
        );
    }
    let cams = sd
        .iter()
        .filter(|r| r["fileformat"] == "jpg" && r["is_key_frame"] == true)
        .count();
    assert_eq!(cams, 2 * keyframes, "both cameras on every keyframe");
    let anns = json(&v.join("sample_annotation.json"));
    let anns = anns.as_array().expect("annotations");
    assert!(
        anns.iter().any(|a| a["num_lidar_pts"].as_u64() > Some(0)),
        "some box holds LiDAR points"
    );
    assert!(
        anns.iter()
            .all(|a| ["1", "2", "3", "4"].contains(&a["visibility_token"].as_str().unwrap_or(""))),
        "every box has a nuScenes visibility level"
    );
    assert!(
        anns.iter().any(|a| a["visibility_token"] == "4"),
        "some box is in plain sight"
    );

    // The planning arrays: a row per keyframe; a row's future occupancy is
    // the later keyframe's grid, byte for byte as the log has it.
    let p = ds.join("planning");
    let meta = json(&p.join("meta.json"));
    assert_eq!(meta["rows"].as_u64(), Some(keyframes as u64));
    let (header, occ) = npy(&p.join("occupancy.npy"));
    let cells = (grids[0].data.len() / 2) as u64;
    assert!(header.contains(&format!("({keyframes}, ")), "{header}");
    assert_eq!(occ.len() as u64, keyframes as u64 * cells);
    let (_, fut) = npy(&p.join("future_occupancy.npy"));
    let fut: Vec<i32> = fut
        .chunks_exact(4)
        .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let steps = meta["future_occupancy_steps"].as_u64().expect("steps") as usize;
    let row = |i: usize| &occ[i * cells as usize..(i + 1) * cells as usize];
    let packed = |g: &VoxelGrid| -> Vec<u8> {
        g.data
            .chunks_exact(2)
            .map(|c| {
                c[0] | if c[1] & 1 != 0 { 0x10 } else { 0 } | if c[1] & 2 != 0 { 0x20 } else { 0 }
            })
            .collect()
    };
    let mut checked = 0;
    for i in 0..keyframes {
        assert_eq!(
            row(i),
            packed(&grids[i]).as_slice(),
            "row {i} is its keyframe's grid"
        );
        let j = fut[i * steps];
        if j >= 0 {
            assert_eq!(j as usize, i + 1);
            assert_eq!(row(j as usize), packed(&grids[i + 1]).as_slice());
            checked += 1;
        }
    }
    assert_eq!(
        checked,
        keyframes - 2,
        "every row but each scene's last has a next frame"
    );
    let splits = json(&ds.join("splits.json"));
    assert_eq!(
        splits["val"].as_array().map(|v| v.len()),
        Some(2),
        "{splits}"
    );
    let stats = std::fs::read_to_string(ds.join("stats.md")).expect("stats");
    assert!(stats.contains("2 scenes"), "{stats}");
    assert!(stats.contains("| obstacle-boulder |"), "{stats}");
    assert!(ds.join("stats.png").is_file());

    // The devkit loads it and walks every sample and its sample data.
    let py = mineloop_tests::python::nuscenes_python();
    let out = Command::new(py)
        .arg(mineloop_tests::python::repo_root().join("python/tests/check_nuscenes.py"))
        .arg(&ds)
        .arg("v1.0-test")
        .arg(&p)
        .output()
        .expect("python");
    let stdout = ok(&out);
    assert!(
        stdout.contains(&format!("2 scenes, {keyframes} samples")),
        "{stdout}"
    );
    assert!(
        stdout.contains("CAM_BACK") && stdout.contains("LIDAR_TOP"),
        "{stdout}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_logs_are_refused_with_the_file_named() {
    let dir = std::env::temp_dir().join(unique_session("badexport"));
    std::fs::create_dir_all(&dir).expect("scratch");
    let bad = dir.join("broken.mcap");
    std::fs::write(&bad, b"this is not an MCAP file").expect("write");
    let out = mineloop(&[
        "export",
        "--format",
        "nuscenes",
        "--logs",
        &dir.display().to_string(),
        "--out",
        &dir.join("ds").display().to_string(),
        "--no-progress",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("broken.mcap"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!dir.join("ds").exists(), "nothing written for a bad input");
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).expect("dir");
    let out = mineloop(&[
        "export",
        "--format",
        "planning",
        "--logs",
        &empty.display().to_string(),
        "--out",
        &dir.join("ds").display().to_string(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no collection.json and no .mcap logs"));
    // The paper-scale collection picks its own splits.
    let out = mineloop(&[
        "collect",
        "--paper-scale",
        "--split",
        "val",
        "--out",
        &dir.join("paper").display().to_string(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--paper-scale chooses the splits"));
    assert!(!dir.join("paper").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
