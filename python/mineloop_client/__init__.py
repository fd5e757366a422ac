"""Python client for MineLoop: talk to a running simulator over Zenoh.

- ``Client``: subscribe to frame bundles and episode status, fetch the route,
  send controls (protocol/README.md is the contract).
- ``RouteFollower``: a pure-pursuit policy working from the route and bundles.
- ``MineLoopEnv``: a ``gymnasium.Env`` that starts a simulator per episode.
"""

from .client import Client, EpisodeEnd
from .follower import RouteFollower

__all__ = ["Client", "EpisodeEnd", "RouteFollower", "MineLoopEnv"]


def __getattr__(name):
    # gymnasium is imported only by those who use the environment.
    if name == "MineLoopEnv":
        from .env import MineLoopEnv

        return MineLoopEnv
    raise AttributeError(name)
