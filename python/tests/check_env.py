#!/usr/bin/env python3
"""Checks MineLoopEnv with gymnasium's own environment checker, then runs a
short episode with the Python route follower's actions through it."""

import pathlib
import socket
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from mineloop_client import MineLoopEnv  # noqa: E402
from mineloop_client import env as env_module  # noqa: E402


def check_a_taken_port_is_retried(env) -> None:
    """A simulator whose port is taken before it binds exits; reset() starts
    it again on another port."""
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    drawn = []
    real = env_module._free_port

    def first_taken():
        drawn.append(real() if drawn else taken.getsockname()[1])
        return drawn[-1]

    env_module._free_port = first_taken
    try:
        obs, _ = env.reset(seed=3)
    finally:
        env_module._free_port = real
        taken.close()
    assert len(drawn) == 2, f"one retry after the taken port, drew {drawn}"
    assert env.observation_space.contains(obs), obs


def main() -> int:
    env = MineLoopEnv(time_limit=3.0)
    try:
        check_env(env, skip_render_check=True)
        check_a_taken_port_is_retried(env)
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs), obs
        total, steps, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.8, 0.0], dtype=np.float32))
            total += reward
            steps += 1
            done = terminated or truncated
        assert steps == 30, f"3 s at 10 Hz is 30 steps, got {steps}"
        assert truncated and info["termination"] == "TIMEOUT", info
        assert total > 0.5, f"driving forward earns progress reward, got {total}"
        print(f"check_env passed; episode of {steps} steps, reward {total:.2f}, {info}")
        return 0
    finally:
        env.close()


if __name__ == "__main__":
    sys.exit(main())
