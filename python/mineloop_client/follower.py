"""A route follower in Python: pure pursuit on the route ahead, PI speed
control, slowing for bends and stopping at the goal. It mirrors the Rust
``RouteFollower`` so an external policy can drive a route end to end."""

import math


class RouteFollower:
    def __init__(self, route, wheelbase=5.9, max_steer=0.42, lateral_accel=1.0, decel=0.8):
        self.pts = [(p.position.x, p.position.y, p.s, p.speed_limit) for p in route.points]
        self.length = route.length_m
        self.wheelbase, self.max_steer = wheelbase, max_steer
        self.lateral_accel, self.decel = lateral_accel, decel
        self.index = 0
        self.integral = 0.0

    def _bend_speed(self, i):
        a, c = max(i - 6, 0), min(i + 6, len(self.pts) - 1)
        if a == i or c == i:
            return math.inf
        h1 = math.atan2(self.pts[i][1] - self.pts[a][1], self.pts[i][0] - self.pts[a][0])
        h2 = math.atan2(self.pts[c][1] - self.pts[i][1], self.pts[c][0] - self.pts[i][0])
        dh = (h2 - h1 + math.pi) % (2 * math.pi) - math.pi
        k = abs(dh) / max((self.pts[c][2] - self.pts[a][2]) / 2, 1e-3)
        return math.inf if k < 1e-6 else math.sqrt(self.lateral_accel / k)

    def act(self, bundle, dt=0.1):
        """(steer, throttle, brake) for one frame bundle."""
        ego = bundle.ego
        x, y, yaw, v = ego.pose.position.x, ego.pose.position.y, ego.yaw, ego.speed
        lo, hi = max(self.index - 10, 0), min(self.index + 60, len(self.pts))
        self.index = min(range(lo, hi), key=lambda i: (self.pts[i][0] - x) ** 2 + (self.pts[i][1] - y) ** 2)
        c, s = math.cos(yaw), math.sin(yaw)
        lookahead = min(max(8.0 + v, 10.0), 30.0)
        target, v_target, dist, prev = None, math.inf, 0.0, (0.0, 0.0)
        reach = v * v / (2 * self.decel) + 10.0
        for i in range(self.index, len(self.pts)):
            px, py, ps, limit = self.pts[i]
            ex, ey = c * (px - x) + s * (py - y), -s * (px - x) + c * (py - y)
            dist += math.hypot(ex - prev[0], ey - prev[1])
            prev = (ex, ey)
            if target is None and ex > 0 and math.hypot(ex, ey) >= lookahead:
                target = (ex, ey)
            if dist <= reach:
                v_goal = math.sqrt(2 * 0.6 * max(self.length - ps, 0.0)) + 0.8
                v_pt = min(limit, self._bend_speed(i), v_goal)
                v_target = min(v_target, math.sqrt(v_pt * v_pt + 2 * self.decel * max(dist - 3.0, 0.0)))
            if target is not None and dist > reach:
                break
        if target is None:
            target = prev if prev != (0.0, 0.0) else (lookahead, 0.0)
        curvature = 2 * target[1] / max(target[0] ** 2 + target[1] ** 2, 1e-6)
        steer = max(-1.0, min(1.0, math.atan(self.wheelbase * curvature) / self.max_steer))
        err = v_target - v
        if err < -0.4:
            self.integral = 0.0
            return steer, 0.0, min(max(0.3 * (-err - 0.4), 0.05), 1.0)
        self.integral = min(max(self.integral + err * dt, 0.0), 8.0)
        return steer, min(max(0.35 * err + 0.06 * self.integral, 0.0), 1.0), 0.0
