"""Writes mineloop.json, the Foxglove layout for MineLoop logs and live views.

The panel configurations are built with the official Foxglove SDK's layout
classes (PyPI foxglove-sdk 0.30.3, `foxglove.layouts`), so their keys are the
ones the app reads; they are then arranged in the app's layout-file format
(`configById` plus a split tree), which "Layouts > Import from file..." loads.

    python3 -m venv /tmp/fx && /tmp/fx/bin/pip install foxglove-sdk==0.30.3
    /tmp/fx/bin/python launch/foxglove/make_layout.py

Every topic named here must be one the simulator publishes: the test
`foxglove_layout_names_only_logged_topics` checks it against a real log.
"""

import json
import pathlib

import foxglove.layouts as fl

# The default scenario's roof LiDAR and the four corner OS2-128s of
# `haul-road-full-suite`; Foxglove shows the ones a log has.
LIDARS = [
    "/sensor/lidar/lidar_top",
    "/sensor/lidar/lidar_front_left",
    "/sensor/lidar/lidar_front_right",
    "/sensor/lidar/lidar_rear_left",
    "/sensor/lidar/lidar_rear_right",
]


def config(panel: fl.BasePanel) -> dict:
    """The panel's `config`, as the SDK serialises it."""
    return json.loads(panel.to_json())["config"]


def three_d() -> dict:
    topics = {
        t: fl.BaseRendererPointCloudTopicSettings(
            visible=True,
            point_size=2,
            color_mode="colormap",
            color_field="intensity",
            decay_time=0,
        )
        for t in LIDARS
    }
    topics["/gt/scene"] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
    topics["/gt/agents/scene"] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
    return config(
        fl.ThreeDeePanel(
            config=fl.ThreeDeeConfig(
                follow_tf="ego",
                follow_mode="follow-pose",
                topics=topics,
                camera_state=fl.ThreeDeeCameraState(
                    distance=90,
                    perspective=True,
                    phi=55,
                    target_offset=(0, 0, 0),
                ),
                layers={
                    "grid": fl.BaseRendererGridLayerSettings(
                        layer_id="foxglove.Grid",
                        instance_id="grid",
                        frame_id="ego",
                        size=200,
                        divisions=20,
                        visible=True,
                    )
                },
            )
        )
    )


CAMERAS = [
    "cam_front_left",
    "cam_front",
    "cam_front_right",
    "cam_back_left",
    "cam_back",
    "cam_back_right",
]


def image(cam: str) -> dict:
    return config(
        fl.ImagePanel(
            config=fl.ImageConfig(
                image_mode=fl.ImageModeConfig(
                    image_topic=f"/sensor/camera/{cam}/compressed",
                    calibration_topic=f"/sensor/camera/{cam}/calibration",
                )
            )
        )
    )


def row(ids: list[str]) -> object:
    """A row of panels split evenly."""
    if len(ids) == 1:
        return ids[0]
    return {
        "direction": "row",
        "first": ids[0],
        "second": row(ids[1:]),
        "splitPercentage": 100.0 / len(ids),
    }


def plot(series: list[tuple[str, str]], y_min=None, y_max=None) -> dict:
    return config(
        fl.PlotPanel(
            config=fl.PlotConfig(
                paths=[
                    fl.PlotSeries(value=v, label=label, timestamp_method="receiveTime")
                    for v, label in series
                ],
                min_y_value=y_min,
                max_y_value=y_max,
                show_legend=True,
                legend_display="top",
            )
        )
    )


def raw(topic: str) -> dict:
    return config(
        fl.RawMessagesPanel(config=fl.RawMessagesConfig(topic_path=topic, expansion="all"))
    )


def main() -> None:
    panels = {
        "3D!scene": three_d(),
        **{f"Image!{c}": image(c) for c in CAMERAS},
        "Plot!controls": plot(
            [
                ("/sim/applied_control.steer", "steer"),
                ("/sim/applied_control.throttle", "throttle"),
                ("/sim/applied_control.brake", "brake"),
            ],
            y_min=-1,
            y_max=1,
        ),
        "Plot!speed": plot(
            [
                ("/sim/ego.speed", "speed (m/s)"),
                ("/sim/navigation.speed_limit", "limit (m/s)"),
                ("/sim/navigation.lateral_offset", "lateral offset (m)"),
            ]
        ),
        "RawMessages!status": raw("/sim/status"),
        "RawMessages!navigation": raw("/sim/navigation"),
    }
    layout = {
        "configById": panels,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": {
                "direction": "column",
                "first": "3D!scene",
                "second": {
                    "direction": "column",
                    "first": row([f"Image!{c}" for c in CAMERAS[:3]]),
                    "second": row([f"Image!{c}" for c in CAMERAS[3:]]),
                    "splitPercentage": 50,
                },
                "splitPercentage": 55,
            },
            "second": {
                "direction": "column",
                "first": "Plot!controls",
                "second": {
                    "direction": "column",
                    "first": "Plot!speed",
                    "second": {
                        "direction": "row",
                        "first": "RawMessages!status",
                        "second": "RawMessages!navigation",
                        "splitPercentage": 50,
                    },
                    "splitPercentage": 50,
                },
                "splitPercentage": 33,
            },
            "splitPercentage": 62,
        },
    }
    out = pathlib.Path(__file__).with_name("mineloop.json")
    out.write_text(json.dumps(layout, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
