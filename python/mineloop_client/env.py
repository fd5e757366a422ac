"""A ``gymnasium.Env`` over MineLoop: ``reset()`` starts a fresh simulator
process (lockstep, its own session and loopback port), ``step(action)`` sends
one control and returns the next synchronized observation."""

import os
import pathlib
import random
import shutil
import socket
import subprocess
import time
import uuid

import gymnasium as gym
import numpy as np

from .client import Client, EpisodeEnd
from .proto import episode

# Episodes that end on these are "terminated" (a state of the MDP); the
# others (time limit, unresponsive policy, interruption) are "truncated".
_TERMINAL = {
    episode.TERMINATION_ROUTE_COMPLETED,
    episode.TERMINATION_COLLISION,
    episode.TERMINATION_OFF_ROAD,
}


# Where listening ports are drawn: below Linux's default ephemeral range
# (32768 to 60999), from which the kernel gives outgoing connections (other
# runs' Zenoh peers) their ports, as the Rust side's free_loopback_port does.
# A port 0 answer comes from the ephemeral range and was seen taken before
# the simulator could bind it.
_LISTEN_PORTS = range(20000, 32000)
_ports = random.SystemRandom()


def _free_port() -> int:
    for _ in range(64):
        port = _ports.choice(_LISTEN_PORTS)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sim_binary(sim_bin):
    if sim_bin:
        return str(sim_bin)
    d = os.environ.get("MINELOOP_BIN_DIR")
    if d and (pathlib.Path(d) / "mineloop-sim").exists():
        return str(pathlib.Path(d) / "mineloop-sim")
    found = shutil.which("mineloop-sim")
    if found:
        return found
    raise FileNotFoundError("mineloop-sim not found: pass sim_bin=, set MINELOOP_BIN_DIR or put it on PATH")


class MineLoopEnv(gym.Env):
    """Observation (float32, 8): speed (m/s), heading error to the route
    ahead (rad), lateral offset (m), target point in the ego frame (x, y in
    m), route completion (0-1), speed limit (m/s), steering angle (rad).
    Action (float32, 3): steer in [-1, 1], throttle in [0, 1], brake in [0, 1].
    Reward: metres of route progress / 10 per step, -10 on collision, -5 on
    leaving the road for good, +10 on completing the route."""

    metadata = {"render_modes": []}

    def __init__(self, scenario="haul-road-short", sim_bin=None, time_limit=None, lidar=False, extra_args=()):
        super().__init__()
        # Generous bounds: an episode ends (off-road) long before they are reached.
        limits = np.array([40.0, np.pi, 1000.0, 1000.0, 1000.0, 1.0, 40.0, 1.0], dtype=np.float32)
        low = -limits
        low[5] = 0.0
        low[6] = 0.0
        self.observation_space = gym.spaces.Box(low, limits, dtype=np.float32)
        self.action_space = gym.spaces.Box(
            low=np.array([-1.0, 0.0, 0.0], dtype=np.float32),
            high=np.array([1.0, 1.0, 1.0], dtype=np.float32),
            dtype=np.float32,
        )
        self._sim_bin = _sim_binary(sim_bin)
        self._scenario = scenario
        self._time_limit = time_limit
        self._lidar = lidar
        self._extra = list(extra_args)
        self._proc = None
        self._client = None
        self._bundle = None
        self._obs = None

    def _observe(self, b):
        n, ego = b.navigation, b.ego
        # Heading error towards the target point, in the ego frame.
        heading_err = float(np.arctan2(n.target_point_ego.y, max(n.target_point_ego.x, 1e-3)))
        rc = min(max(n.progress_m / n.route_length_m, 0.0), 1.0) if n.route_length_m > 0 else 0.0
        return np.array(
            [ego.speed, heading_err, n.lateral_offset, n.target_point_ego.x, n.target_point_ego.y, rc, n.speed_limit, ego.steering_angle],
            dtype=np.float32,
        )

    def _stop(self):
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._proc is not None:
            if self._proc.poll() is None:
                self._proc.terminate()
                try:
                    self._proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    self._proc.kill()
                    self._proc.wait()
            self._proc = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._stop()
        # A simulator that exits before it serves the route (its port taken
        # between the check and its bind, say) is started again on another
        # port, up to three times.
        for attempt in range(3):
            session = f"gym-{uuid.uuid4().hex[:12]}"
            endpoint = f"tcp/127.0.0.1:{_free_port()}"
            args = [self._sim_bin, "--session", session, "--listen", endpoint, "--wait-for", "policy", "--scenario", self._scenario]
            if seed is not None:
                args += ["--seed", str(seed)]
            if self._time_limit is not None:
                args += ["--time-limit", str(self._time_limit)]
            if not self._lidar:
                args.append("--no-lidar")
            args += self._extra
            self._proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
            self._client = Client(session, endpoint)
            route = self._route()
            if route is not None:
                break
            code = self._proc.returncode
            self._stop()
            if attempt == 2:
                raise RuntimeError(f"mineloop-sim exited with status {code} before serving its route, three times (its stderr says why)")
        self._client.ready()
        first = self._client.next()
        if isinstance(first, EpisodeEnd):
            raise RuntimeError(f"episode ended before its first tick: {first.termination}")
        self._bundle = first
        self._obs = self._observe(first)
        return self._obs, {"tick": first.stamp.tick, "route_length_m": route.length_m, "session": session}

    def _route(self, timeout=30.0):
        """The route, or None where the simulator exited first."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                return None
            try:
                return self._client.route(timeout=1.0)
            except TimeoutError:
                continue
        raise TimeoutError(f"no route from mineloop-sim after {timeout:.0f} s ({self._client.prefix}/sim/route)")

    def step(self, action):
        if self._bundle is None:
            raise RuntimeError("call reset() before step()")
        a = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        before = self._bundle.navigation.progress_m
        self._client.send(self._bundle, float(a[0]), float(a[1]), float(a[2]), source="gymnasium")
        nxt = self._client.next()
        if isinstance(nxt, EpisodeEnd):
            st = nxt.status
            self._bundle = None
            reward = 0.0
            if st.termination == episode.TERMINATION_ROUTE_COMPLETED:
                reward = 10.0
            elif st.termination == episode.TERMINATION_COLLISION:
                reward = -10.0
            elif st.termination == episode.TERMINATION_OFF_ROAD:
                reward = -5.0
            info = {"termination": nxt.termination, "route_completion": st.route_completion, "ticks": st.ticks}
            return self._obs, float(reward), st.termination in _TERMINAL, st.termination not in _TERMINAL, info
        self._bundle = nxt
        self._obs = self._observe(nxt)
        reward = (nxt.navigation.progress_m - before) / 10.0
        return self._obs, float(reward), False, False, {"tick": nxt.stamp.tick}

    def close(self):
        self._stop()
        super().close()
