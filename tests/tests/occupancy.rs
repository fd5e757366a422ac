//! `mineloop run --occupancy`: the occupancy ground truth in the log, on
//! every keyframe, around the ego, with what the LiDAR saw.

use std::time::Duration;

use mineloop_protocol::decode;
use mineloop_protocol::foxglove::VoxelGrid;
use mineloop_protocol::v1::EgoState;
use mineloop_tests::Run;

#[test]
fn occupancy_is_logged_on_keyframes_around_the_ego() {
    let mut run = Run::start(
        "occupancy",
        &["--time-limit", "3", "--occupancy", "--lidar-columns", "128"],
    );
    run.finish(Duration::from_secs(180));
    let msgs = mineloop_recorder::read_messages(&run.log).expect("log");
    let grids: Vec<(u64, VoxelGrid)> = msgs
        .iter()
        .filter(|m| m.topic == "/gt/occupancy")
        .map(|m| (m.log_time, decode::<VoxelGrid>(&m.data).expect("VoxelGrid")))
        .collect();
    // Ticks 0, 5, ..., 25 of a 3 s episode.
    let times: Vec<u64> = grids.iter().map(|(t, _)| *t).collect();
    assert_eq!(times, (0..6).map(|k| k * 500_000_000).collect::<Vec<_>>());
    let egos: Vec<(u64, EgoState)> = msgs
        .iter()
        .filter(|m| m.topic == "/sim/ego")
        .map(|m| (m.log_time, decode::<EgoState>(&m.data).expect("ego")))
        .collect();
    for (t, g) in &grids {
        assert_eq!((g.column_count, g.row_count), (200, 200));
        assert_eq!(g.data.len(), 200 * 200 * 40 * 2);
        assert_eq!(g.frame_id, "world");
        // The grid is centred on the ego, 6 m below its pose origin.
        let ego = &egos
            .iter()
            .find(|(te, _)| te == t)
            .expect("ego at the keyframe")
            .1;
        let e = ego.pose.and_then(|p| p.position).expect("ego position");
        let pose = g.pose.expect("pose");
        let o = pose.position.expect("origin");
        let q = pose.orientation.expect("orientation");
        let yaw = 2.0 * q.z.atan2(q.w);
        let centre = (
            o.x + 50.0 * yaw.cos() - 50.0 * yaw.sin(),
            o.y + 50.0 * yaw.sin() + 50.0 * yaw.cos(),
        );
        assert!(
            (centre.0 - e.x).hypot(centre.1 - e.y) < 1e-6,
            "{centre:?} vs {e:?}"
        );
        assert!((o.z - (e.z - 6.0)).abs() < 1e-6);
        let seen = g.data.chunks(2).filter(|c| c[1] != 0).count();
        let road = g.data.chunks(2).filter(|c| c[0] == 2).count();
        assert!(seen > 1000, "voxels seen by the LiDAR: {seen}");
        assert!(road > 10_000, "road voxels under the ego: {road}");
    }
}
