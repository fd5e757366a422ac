#!/usr/bin/env python3
"""Writes mineloop-v9.toml, MineLoop's benchmark route set (v2 added the
work-zone, loading-departure and dumping-approach tasks to v1's five; v3
the intersection task, v4 the pit-ascent task, v5 the t-junction task, v6
the junction-turn task and v7 the t-junction-turn and blind-intersection
tasks, each appended so that the other routes keep their seeds; v8 moved
the blind-intersection task's stockpile into the junction's corner, where
the world places it on each map, and changed nothing else; v9 added the
network task).

Every task under every weather, in three splits with disjoint seeds (a seed
is the whole map): train 4 seeds per task and weather, val 1, test 2. Run it
from this folder; the output is committed, so a change to the set is a
reviewed diff and the set's version changes with it.
"""

TASKS = {
    # Following the haul road with machines ahead and coming the other way.
    "haul-road": dict(base="haul-road-short", oncoming_per_km=3.0, same_direction_per_km=1.5,
                      time_limit_s=200.0),
    # A boulder fallen into the ego's lane: pass it through the other lane.
    "obstacle-boulder": dict(base="haul-road-short", oncoming_per_km=3.0, same_direction_per_km=0.0,
                             obstacle="boulder", obstacle_at=0.6, time_limit_s=200.0),
    # A broken-down haul truck in the ego's lane.
    "broken-down-truck": dict(base="haul-road-short", oncoming_per_km=3.0,
                              same_direction_per_km=0.0, obstacle="broken-down-truck",
                              obstacle_at=0.6, time_limit_s=200.0),
    # A work zone closes the ego's lane for 60 m (cone tapers in and out):
    # detour through the oncoming lane when it is clear. No traffic ahead
    # in the ego's lane: agents do not yet overtake, and would queue at the
    # cones for good.
    "work-zone": dict(base="haul-road-short", oncoming_per_km=1.5, same_direction_per_km=0.0,
                      work_zone_at=0.45, work_zone_m=60.0, time_limit_s=300.0),
    # Depart from the loading area: start beside the excavator at the face,
    # past an empty truck queued for it, out onto the haul road (15 km/h
    # on the pad).
    "loading-departure": dict(base="haul-road-short", oncoming_per_km=3.0,
                              same_direction_per_km=0.0, loading_area=True, time_limit_s=200.0),
    # Approach the dumping area and stop at the dump point, short of the
    # dump-edge berm above the crest (15 km/h on the pad).
    "dumping-approach": dict(base="haul-road-short", oncoming_per_km=3.0,
                             same_direction_per_km=0.0, dumping_area=True, time_limit_s=200.0),
    # Loaded up a 10 % ramp, 25 km/h on the ramp.
    "ramp-ascent": dict(base="haul-road-short", length_m=600.0, max_grade=0.10, ramp="ascent",
                        ramp_speed_limit_kmh=25.0, payload_kg=226800.0, oncoming_per_km=2.0,
                        same_direction_per_km=0.0, time_limit_s=260.0),
    # Empty down a 10 % ramp into the pit, 20 km/h on the ramp.
    "ramp-descent": dict(base="haul-road-short", length_m=600.0, max_grade=0.10, ramp="descent",
                         ramp_speed_limit_kmh=20.0, payload_kg=0.0, oncoming_per_km=2.0,
                         same_direction_per_km=0.0, time_limit_s=260.0),
    # Cross a junction on a level road: a crossing haul road with traffic
    # both ways (one machine timed to arrive with the ego). Who has the
    # right of way changes route by route (see PRIORITIES).
    "intersection": dict(base="haul-road-junction", oncoming_per_km=1.5,
                         same_direction_per_km=0.0, crossing_per_km=2.0, junction_at=0.5,
                         time_limit_s=240.0),
    # Loaded from the shovel on the floor of an 80 m open pit, up its
    # benched walls on a spiral ramp at 9 % (25 km/h), over the rim to the
    # dump, among the trucks of the load-haul-dump cycle.
    "pit-ascent": dict(base="open-pit", oncoming_per_km=3.0, same_direction_per_km=2.0,
                       time_limit_s=600.0),
    # Past a T-junction on a level road: the arm's machines give way, then
    # turn onto the road ahead of the ego or across its lane, and some of
    # the oncoming ones turn off into the arm. The arm's side and who has
    # the right of way change route by route (see ARMS, PRIORITIES).
    "t-junction": dict(base="haul-road-t-junction", oncoming_per_km=2.0,
                       same_direction_per_km=0.0, crossing_per_km=3.0, junction_at=0.5,
                       time_limit_s=240.0),
    # Turn at a crossroads onto the crossing road: left across the
    # oncoming lane (one of its machines timed to meet the ego there) or
    # right, among the crossing road's traffic both ways. Which way and who
    # has the right of way change route by route (see TURNS, PRIORITIES).
    "junction-turn": dict(base="haul-road-left-turn", oncoming_per_km=3.0,
                          same_direction_per_km=0.0, crossing_per_km=2.0, junction_at=0.4,
                          time_limit_s=300.0),
    # Turn off the road into a T-junction's arm: right, or left across the
    # oncoming lane, giving way to the road's straight-on machines and
    # meeting the arm's machines coming out. Turning left, one of the
    # oncoming lane's machines is timed to meet the ego at the box; turning
    # right, nothing is timed (the arm's machines come at random). The arm's
    # side (the turn follows it) and who has the right of way change route
    # by route (see ARMS, TURNS, PRIORITIES).
    "t-junction-turn": dict(base="haul-road-t-junction", oncoming_per_km=3.0,
                            same_direction_per_km=0.0, crossing_per_km=3.0, junction_at=0.4,
                            time_limit_s=300.0),
    # The intersection task with a stockpile (16 m foot, 9 m high) in the
    # crossroads' corner on the ego's right, before the box: the world puts
    # it on the corner's bisector as near the box as its foot clears both
    # roads' berms, so on every map it hides the crossing road's right arm
    # from the approach where a machine on a collision course would be. Who
    # has the right of way changes route by route (see PRIORITIES).
    "blind-intersection": dict(base="haul-road-junction", oncoming_per_km=1.5,
                               same_direction_per_km=0.0, crossing_per_km=2.0, junction_at=0.5,
                               stockpile_corner="right", time_limit_s=240.0),
    # Through a road network (`haul-road-network`): past a T-junction at
    # 150 m (the haul road's right of way, the arm's machines turning onto
    # it and some of the road's into the arm), then at a crossroads at
    # 330 m whose crossing road has the right of way: straight on (one of
    # its machines timed to meet the ego), or turning there, left across
    # the oncoming lane (its first machine timed) or right onto the
    # crossing road. Which way changes route by route (see TURNS).
    "network": dict(base="haul-road-network", oncoming_per_km=1.5, same_direction_per_km=0.0,
                    crossing_per_km=2.0, time_limit_s=300.0),
}
# Who has the right of way at a task's junction, by route seed: the
# crossing road (the ego gives way), the ego's road, or neither (the
# machines' ranks decide), in turn.
PRIORITIES = {"intersection": ["crossing", "haul-road", "none"],
              "t-junction": ["haul-road", "haul-road", "none", "none"],
              "junction-turn": ["haul-road", "haul-road", "crossing", "crossing", "none", "none"],
              "t-junction-turn": ["haul-road", "haul-road", "none", "none"],
              "blind-intersection": ["crossing", "haul-road", "none"]}
# The side of a T-junction's arm, by route seed, in turn.
ARMS = {"t-junction": ["right", "left"], "t-junction-turn": ["right", "left"]}
# Which way the ego turns at a task's junction, by route seed, in turn.
TURNS = {"junction-turn": ["left", "right"], "t-junction-turn": ["right", "left"],
         "network": ["straight", "left", "right"]}
# Where a task's turning routes turn, on a road with several junctions.
TURN_AT = {"network": "junction-2"}
# Rain also wets the road (lower tyre friction).
WEATHERS = {"clear": {}, "dust:0.6": {}, "fog:0.5": {}, "rain:0.6": {"road_condition": "wet"},
            "night:1.0": {}}
SPLITS = {"train": (1000, 4), "val": (2000, 1), "test": (3000, 2)}


def value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


def main():
    out = ['# MineLoop benchmark routes, version 9. Generated by make_routes.py: edit that.',
           'version = "mineloop-v9"', '']
    for split, (seed0, per) in SPLITS.items():
        seed = seed0
        for task, spec in TASKS.items():
            for weather, extra in WEATHERS.items():
                for k in range(per):
                    seed += 1
                    kind = weather.split(":")[0]
                    fields = dict(id=f"{split}-{task}-{kind}-{k + 1:02d}", split=split, task=task,
                                  base=spec["base"], seed=seed, weather=weather)
                    fields.update({k2: v for k2, v in spec.items() if k2 != "base"})
                    if task in PRIORITIES:
                        fields["junction_priority"] = PRIORITIES[task][seed % len(PRIORITIES[task])]
                    if task in ARMS:
                        fields["junction_arms"] = ARMS[task][seed % len(ARMS[task])]
                    if task in TURNS:
                        fields["route_turn"] = TURNS[task][seed % len(TURNS[task])]
                        if task in TURN_AT and fields["route_turn"] != "straight":
                            fields["route_junction"] = TURN_AT[task]
                    fields.update(extra)
                    out.append("[[route]]")
                    out += [f"{k2} = {value(v)}" for k2, v in fields.items()]
                    out.append("")
    with open("mineloop-v9.toml", "w") as f:
        f.write("\n".join(out))


if __name__ == "__main__":
    main()
