"""A Zenoh client of one MineLoop session (see protocol/README.md)."""

import json
import queue
import struct
import time
from dataclasses import dataclass
from typing import Optional

import zenoh

from .proto import episode, policy_to_sim, sim_to_policy


@dataclass
class EpisodeEnd:
    """The simulator's final status: the episode is over."""

    status: "episode.EpisodeStatus"

    @property
    def termination(self) -> str:
        """e.g. ``ROUTE_COMPLETED``, ``TIMEOUT``."""
        return episode.Termination.Name(self.status.termination).removeprefix("TERMINATION_")


def attachment(tick: int, sim_time_ns: int) -> bytes:
    """The 16-byte attachment: tick, then sim time in ns, both u64 little-endian."""
    return struct.pack("<QQ", tick, sim_time_ns)


def sim_time_ns(stamp) -> int:
    return stamp.sim_time.seconds * 1_000_000_000 + stamp.sim_time.nanos


class Client:
    """Connects to the simulator of ``session`` at ``endpoint`` as a peer,
    with multicast scouting off (nothing leaves the machine by default)."""

    def __init__(self, session: str = "default", endpoint: str = "tcp/127.0.0.1:7447"):
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        self.session = session
        self.prefix = f"mineloop/{session}"
        self.z = zenoh.open(conf)
        self._bundles: "queue.Queue[bytes]" = queue.Queue()
        self._final: "queue.Queue[bytes]" = queue.Queue()
        self._subs = [
            self.z.declare_subscriber(f"{self.prefix}/sim/bundle", lambda s: self._bundles.put(s.payload.to_bytes())),
            self.z.declare_subscriber(f"{self.prefix}/sim/status", self._on_status),
        ]
        self._pub = self.z.declare_publisher(f"{self.prefix}/policy/control", express=True)
        self._token = None

    def _on_status(self, sample) -> None:
        st = episode.EpisodeStatus.FromString(sample.payload.to_bytes())
        if st.state == episode.EPISODE_STATE_FINISHED:
            self._final.put(st)

    def route(self, timeout: float = 30.0) -> "sim_to_policy.Route":
        """The episode's route, from the simulator's queryable."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for reply in self.z.get(f"{self.prefix}/sim/route", timeout=0.5):
                if reply.ok is not None:
                    return sim_to_policy.Route.FromString(reply.ok.payload.to_bytes())
            time.sleep(0.1)
        raise TimeoutError(f"no route on {self.prefix}/sim/route after {timeout:.0f} s: is mineloop-sim running?")

    def ready(self) -> None:
        """Announces this policy (the simulator waits for it before tick 0)."""
        if self._token is None:
            self._token = self.z.liveliness().declare_token(f"{self.prefix}/alive/policy")

    def next(self, timeout: float = 30.0):
        """The next ``FrameBundle``, or an ``EpisodeEnd`` once the episode is over."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                return sim_to_policy.FrameBundle.FromString(self._bundles.get(timeout=0.05))
            except queue.Empty:
                pass
            try:
                return EpisodeEnd(self._final.get_nowait())
            except queue.Empty:
                pass
            if time.monotonic() > deadline:
                raise TimeoutError(f"no bundle on {self.prefix}/sim/bundle for {timeout:.0f} s")

    def send(self, bundle, steer: float, throttle: float, brake: float, source: str = "python") -> None:
        """Answers ``bundle`` with a control stamped with its tick."""
        c = policy_to_sim.Control(
            tick=bundle.stamp.tick, steer=steer, throttle=throttle, brake=brake, source=source
        )
        self._pub.put(c.SerializeToString(), attachment=attachment(bundle.stamp.tick, sim_time_ns(bundle.stamp)))

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self.z.close()
