"""The route file of one scenario: vehicle types and the vehicles placed at t = 0."""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

from sumo_cavoid.scenario import SUMO_MODELS, Scenario, front_position_m

# SUMO's own models as baselines: deterministic (sigma 0, speed factor 1), v_des as maxSpeed,
# and comfortable limits of a passenger car (SUMO's defaults) so the baselines behave as shipped.
_MODEL_ATTRS = {
    "sumo:ACC": 'carFollowModel="ACC"',
    "sumo:CACC": 'carFollowModel="CACC"',
    "sumo:IDM": 'carFollowModel="IDM"',
    "sumo:EIDM": 'carFollowModel="EIDM" sigma="0"',
    "sumo:Krauss": 'carFollowModel="Krauss" sigma="0"',
}
# Vehicles whose speed this package commands: SUMO's limits far beyond any car, so that SUMO never
# clips a command (the controller and plant own the physics) and a bad controller really crashes.
_COMMANDED_ATTRS = 'carFollowModel="Krauss" sigma="0" accel="20" decel="20" emergencyDecel="20"'

SSM_PARAMS = {
    "has.ssm.device": "true",
    "device.ssm.measures": "TTC DRAC PET",
    "device.ssm.thresholds": "3.0 3.0 2.0",
    "device.ssm.range": "100",
    "device.ssm.trajectories": "false",
    "device.ssm.geo": "false",
}


def route_xml(scenario: Scenario, ssm_file: str) -> str:
    """Vehicle types, the route and every vehicle of ``scenario`` as a SUMO route file."""
    ego, road = scenario.ego, scenario.road
    model = _MODEL_ATTRS.get(ego.controller, _COMMANDED_ATTRS)
    ego_max = ego.set_speed_mps if ego.controller in SUMO_MODELS else 70.0
    lines = [
        "<routes>",
        f'    <vType id="ego" {model} length="{ego.length_m:g}" width="{ego.width_m:g}" '
        f'minGap="2.5" maxSpeed="{ego_max:.6f}" speedFactor="1" speedDev="0"/>',
    ]
    types = {(v.length_m, v.width_m) for v in scenario.vehicles}
    type_ids = {}
    for i, (length, width) in enumerate(sorted(types)):
        type_ids[(length, width)] = f"other{i}"
        lines.append(
            f'    <vType id="other{i}" {_COMMANDED_ATTRS} length="{length:g}" width="{width:g}" '
            'minGap="2.5" maxSpeed="70" speedFactor="1" speedDev="0"/>'
        )
    lines.append(f'    <route id="main" edges="{" ".join(road.route_edges)}"/>')
    placed = [
        (ego.start_m, "ego", "ego", ego.lane, ego.speed_kmh / 3.6, True),
        *(
            (front_position_m(ego, v), v.id, type_ids[(v.length_m, v.width_m)], v.lane,
             v.speed_mps_at(0.0), False)
            for v in scenario.vehicles
        ),
    ]  # fmt: skip
    for front_m, vid, vtype, lane, speed, is_ego in placed:
        lines.append(
            f'    <vehicle id={quoteattr(vid)} type="{vtype}" route="main" depart="0" '
            f'departLane="{lane}" departPos="{front_m:.6f}" departSpeed="{speed:.6f}" '
            'insertionChecks="none">'
        )
        if is_ego:
            params = {**SSM_PARAMS, "device.ssm.file": ssm_file}
            lines += [f'        <param key="{k}" value={quoteattr(v)}/>' for k, v in params.items()]
        lines.append("    </vehicle>")
    lines.append("</routes>")
    return "\n".join(lines) + "\n"
