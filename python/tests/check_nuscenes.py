#!/usr/bin/env python3
"""Loads a `mineloop export --format nuscenes` dataset with the official
nuScenes devkit (PyPI nuscenes-devkit) and iterates every scene, sample and
sample_data, as a user's training code would; checks a few things for
sense. Usage: check_nuscenes.py DATAROOT VERSION [PLANNING_DIR]"""

import os
import sys

import numpy as np
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud


def check_nuscenes(root: str, version: str) -> None:
    nusc = NuScenes(version=version, dataroot=root, verbose=False)
    samples = sample_data = boxes = points_in_boxes = 0
    channels = set()
    for scene in nusc.scene:
        token = scene["first_sample_token"]
        seen = 0
        last_ts = -1
        while token:
            sample = nusc.get("sample", token)
            assert sample["timestamp"] > last_ts, "samples in time order"
            last_ts = sample["timestamp"]
            assert sample["data"], f"sample {token} has data"
            for channel, sd_token in sample["data"].items():
                channels.add(channel)
                sd = nusc.get("sample_data", sd_token)
                assert sd["is_key_frame"]
                path, anns, intrinsic = nusc.get_sample_data(sd_token)
                assert os.path.isfile(path), path
                if sd["sensor_modality"] == "lidar":
                    pc = LidarPointCloud.from_file(path)
                    assert pc.points.shape[0] == 4 and pc.points.shape[1] > 0
                    # Sensor-frame points: the nearest return is beyond the
                    # minimum range, none beyond the maximum.
                    r = np.linalg.norm(pc.points[:3], axis=0)
                    assert r.min() > 0.5 and r.max() < 250.0, (r.min(), r.max())
                else:
                    assert intrinsic.shape == (3, 3) and intrinsic[0, 0] > 0
                    assert sd["width"] > 0 and sd["height"] > 0
                    with open(path, "rb") as f:
                        assert f.read(2) == b"\xff\xd8", "a JPEG"
                # Walk the sweeps back to the previous keyframe.
                prev = sd["prev"]
                while prev:
                    p = nusc.get("sample_data", prev)
                    assert os.path.isfile(os.path.join(root, p["filename"]))
                    sample_data += 1
                    if p["is_key_frame"]:
                        break
                    prev = p["prev"]
                sample_data += 1
            for ann_token in sample["anns"]:
                ann = nusc.get("sample_annotation", ann_token)
                w, l, h = ann["size"]
                assert l >= w > 0 and h > 0, ann["size"]
                assert abs(np.linalg.norm(ann["rotation"]) - 1.0) < 1e-6
                boxes += 1
                points_in_boxes += ann["num_lidar_pts"]
                if ann["prev"]:
                    v = nusc.box_velocity(ann_token)
                    assert np.all(np.isfinite(v[:2])) and np.linalg.norm(v[:2]) < 30.0, v
            samples += 1
            seen += 1
            token = sample["next"]
        assert seen == scene["nbr_samples"], (seen, scene["nbr_samples"])
    assert samples == len(nusc.sample)
    assert boxes == len(nusc.sample_annotation)
    for log in nusc.log:
        assert log["map_token"], "every log has its map"
    print(
        f"nuscenes: {len(nusc.scene)} scenes, {samples} samples, "
        f"{sample_data} sample_data visited, {boxes} boxes "
        f"({points_in_boxes} LiDAR points in them), channels {sorted(channels)}"
    )
    return nusc


def check_planning(planning: str, nusc) -> None:
    import json

    meta = json.load(open(os.path.join(planning, "meta.json")))
    n = meta["rows"]
    load = lambda name: np.load(os.path.join(planning, name), mmap_mode="r")
    occ = load("occupancy.npy")
    assert occ.shape == (n, *meta["occupancy"]["shape_zyx"]), occ.shape
    tokens = load("sample_token.npy")
    ego = load("ego_state.npy")
    traj = load("future_trajectory.npy")
    valid = load("future_valid.npy")
    fut = load("future_occupancy.npy")
    scene = load("scene.npy")
    assert ego.shape == (n, len(meta["ego_state_columns"]))
    assert traj.shape == (n, meta["future_waypoints"], 3)
    sample_tokens = {s["token"] for s in nusc.sample}
    for i in range(n):
        assert tokens[i].decode() in sample_tokens, "the row's sample is in the nuScenes export"
        for j in fut[i]:
            if j >= 0:
                assert j > i and scene[j] == scene[i], "future rows are later rows of the scene"
    # A moving ego's future waypoints lie ahead of it.
    moving = ego[:, meta["ego_state_columns"].index("speed_mps")] > 2.0
    ok = valid[:, 0].astype(bool) & moving
    assert ok.any() and (traj[ok, 0, 0] > 0.0).all(), "waypoints ahead"
    cls = occ & meta["occupancy"]["class_mask"]
    assert cls.max() <= 10
    seen = (occ & (meta["occupancy"]["lidar_bit"] | meta["occupancy"]["camera_bit"])) != 0
    assert seen.any() and not seen.all(), "some voxels seen, some unknown"
    print(f"planning: {n} rows, occupancy {occ.shape}, {int(seen.mean() * 100)} % of voxels seen")


if __name__ == "__main__":
    nusc = check_nuscenes(sys.argv[1], sys.argv[2])
    if len(sys.argv) > 3:
        check_planning(sys.argv[3], nusc)
