"""Rebuild networks/ and routes/: the default straight and curved roads as plain XML and .net.xml.

Run from the project root: ``python scripts/build_networks.py``. The package builds the same roads
on demand (cached by their parameters); these copies are for opening in sumo-gui or netedit.
"""

from pathlib import Path

from sumo_cavoid.scenario.road import EDGE_ID, Road
from sumo_cavoid.sim.roads import build_network

ROOT = Path(__file__).resolve().parent.parent
ROADS = {
    "straight": Road(kind="straight", lanes=2, lane_width_m=4.0, length_m=3000.0),
    "curved_r500_left": Road(
        kind="curved", radius_m=500.0, arc_deg=180.0, lead_in_m=0.0, run_out_m=200.0
    ),
    "curved_r250_left": Road(kind="curved", radius_m=250.0, arc_deg=180.0),
    "curved_r250_right": Road(kind="curved", radius_m=-250.0, arc_deg=180.0),
}
ROUTE = """<routes>
    <vType id="car" length="4.5" width="1.8" sigma="0"/>
    <route id="main" edges="{edge}"/>
    <!-- the paper's section 5.1 start: a leader at 36 km/h 65 m ahead of an ego at 72 km/h -->
    <vehicle id="lead" type="car" route="main" depart="0" departLane="{lane}" departPos="89.5"
             departSpeed="10" insertionChecks="none"/>
    <vehicle id="ego" type="car" route="main" depart="0" departLane="{lane}" departPos="20"
             departSpeed="20" insertionChecks="none"/>
</routes>
"""

if __name__ == "__main__":
    (ROOT / "routes").mkdir(exist_ok=True)
    for name, road in ROADS.items():
        net = build_network(road, out_dir=ROOT / "networks", name=name)
        lane = road.lanes - 1 if road.kind == "curved" and road.radius_m > 0 else 0
        (ROOT / "routes" / f"{name}.rou.xml").write_text(ROUTE.format(edge=EDGE_ID, lane=lane))
        print(net.relative_to(ROOT))
