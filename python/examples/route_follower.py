#!/usr/bin/env python3
"""An external MineLoop policy in Python: drives the session's route with a
pure-pursuit follower until the simulator reports the end of the episode.

    mineloop run --policy external --session demo --listen tcp/127.0.0.1:7447 &
    python python/examples/route_follower.py --session demo
"""

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from mineloop_client import Client, EpisodeEnd, RouteFollower  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--session", default="default")
    ap.add_argument("--endpoint", default="tcp/127.0.0.1:7447")
    args = ap.parse_args()
    client = Client(args.session, args.endpoint)
    try:
        follower = RouteFollower(client.route())
        client.ready()
        controls = 0
        while True:
            msg = client.next(timeout=60)
            if isinstance(msg, EpisodeEnd):
                st = msg.status
                print(f"episode ended: {msg.termination}, route completion {100 * st.route_completion:.1f} %, "
                      f"{st.ticks} ticks, {controls} controls sent")
                return 0 if msg.termination == "ROUTE_COMPLETED" else 1
            steer, throttle, brake = follower.act(msg)
            client.send(msg, steer, throttle, brake, source="python-route-follower")
            controls += 1
    finally:
        client.close()


if __name__ == "__main__":
    sys.exit(main())
