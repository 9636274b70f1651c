"""Route files: vehicle types, and the vehicles of a scenario (or any list) placed on the road."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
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
# Vehicles whose speed this package commands: speed mode 32 (sim.SPEED_MODE_UNCHECKED) means SUMO
# never clips a command to these limits (the controller and plant own the physics, and a bad
# controller really crashes). decel is what SUMO's insertion checks assume the car can brake at:
# a passenger car's 4.5 m/s^2, so a late arrival enters only where such a car fits.
_COMMANDED_ATTRS = 'carFollowModel="Krauss" sigma="0" accel="20" decel="4.5" emergencyDecel="20"'

SSM_PARAMS = {
    "has.ssm.device": "true",
    "device.ssm.measures": "TTC DRAC PET",
    "device.ssm.thresholds": "3.0 3.0 2.0",
    "device.ssm.range": "100",
    "device.ssm.trajectories": "false",
    "device.ssm.geo": "false",
}


@dataclass(frozen=True)
class Departure:
    """One vehicle of a route file: when, where and how fast it enters."""

    id: str
    vtype: str
    lane: int
    front_m: float  # front bumper's lane position; later departures enter at the road's start
    speed_mps: float
    depart_s: float = 0.0
    params: tuple[tuple[str, str], ...] = ()  # (key, value) of its <param> children


def vtype(type_id: str, controller: str, length_m: float, width_m: float, v_des: float) -> str:
    """A vType: SUMO's own model for ``sumo:*`` drivers, an unchecked shell for the rest."""
    model = _MODEL_ATTRS.get(controller, _COMMANDED_ATTRS)
    max_speed = v_des if controller in SUMO_MODELS else 70.0
    return (
        f'    <vType id="{type_id}" {model} length="{length_m:g}" width="{width_m:g}" '
        f'minGap="2.5" maxSpeed="{max_speed:.6f}" speedFactor="1" speedDev="0"/>'
    )


def route_file(vtypes: Iterable[str], edges: Iterable[str], departures: Iterable[Departure]) -> str:
    """A route file: ``vtypes`` (from :func:`vtype`), one route ``main`` along ``edges``, and
    the vehicles on it."""
    lines = ["<routes>", *vtypes, f'    <route id="main" edges={quoteattr(" ".join(edges))}/>']
    # SUMO reads a route file in order of departure; the stable sort keeps the given order
    for d in sorted(departures, key=lambda d: d.depart_s):
        # at t = 0 exactly where they are put; later arrivals enter at the road's start once
        # SUMO's insertion checks find room (a queue forms, as on a real on-ramp)
        where = (
            f'depart="0" departLane="{d.lane}" departPos="{d.front_m:.6f}" insertionChecks="none"'
            if d.depart_s == 0.0
            else f'depart="{d.depart_s:.3f}" departLane="{d.lane}" departPos="base"'
        )
        lines.append(
            f'    <vehicle id={quoteattr(d.id)} type="{d.vtype}" route="main" {where} '
            f'departSpeed="{d.speed_mps:.6f}">'
        )
        lines += [f'        <param key="{k}" value={quoteattr(v)}/>' for k, v in d.params]
        lines.append("    </vehicle>")
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def route_xml(scenario: Scenario, ssm_file: str) -> str:
    """Vehicle types, the route and every vehicle of ``scenario`` as a SUMO route file."""
    ego = scenario.ego
    vtypes = [vtype("ego", ego.controller, ego.length_m, ego.width_m, ego.set_speed_mps)]
    type_ids: dict[tuple, str] = {}
    for v in scenario.vehicles:
        # one type per distinct driver and body (a SUMO model's v_des is its maxSpeed)
        v_des = v.set_speed_mps if v.controller in SUMO_MODELS else 0.0
        key = (v.controller, v.length_m, v.width_m, v_des)
        if key not in type_ids:
            type_ids[key] = f"other{len(type_ids)}"
            vtypes.append(vtype(type_ids[key], v.controller, v.length_m, v.width_m, v_des))
        type_ids[v.id] = type_ids[key]
    ssm = (*SSM_PARAMS.items(), ("device.ssm.file", ssm_file))
    departures = [
        Departure("ego", "ego", ego.lane, ego.start_m, ego.speed_kmh / 3.6, params=ssm),
        *(
            Departure(
                v.id,
                type_ids[v.id],
                v.lane,
                front_position_m(ego, v),
                v.speed_mps_at(v.depart_s),
                v.depart_s,
            )
            for v in scenario.vehicles
        ),
    ]
    return route_file(vtypes, scenario.road.route_edges, departures)
