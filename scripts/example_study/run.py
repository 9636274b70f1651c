"""The shipped example study (docs/studies.md section 5): a motorway section with an on-ramp
merge and a lane drop, swept over the share of vehicles under cavoid and under SUMO's ACC.

    python scripts/example_study/run.py --out runs/example_study

builds ``motorway.net.xml`` from the plain-XML files here with netconvert (when it is missing or
older than them), runs ``sumo-cavoid batch grid.toml`` (``--grid`` for another grid file) and
``sumo-cavoid report`` on its folder (``OUT/report.html``, ``OUT/figures/sweep.png``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sumo_cavoid import cli
from sumo_cavoid.sim.roads import build_plain

HERE = Path(__file__).resolve().parent


def build(folder: Path = HERE) -> Path:
    """``folder/motorway.net.xml``, built by netconvert from the plain-XML files there."""
    return build_plain(folder, "motorway")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="output folder of the batch")
    parser.add_argument("--grid", default=str(HERE / "grid.toml"), help="grid file to run")
    parser.add_argument("--workers", default=None, help="worker processes (default: one per CPU)")
    args = parser.parse_args(argv)
    build()  # the study's network, beside study.toml (a grid elsewhere names that study)
    batch = ["batch", args.grid, "--out", args.out]
    status = cli.main(batch + (["--workers", args.workers] if args.workers else []))
    if status not in (0, 1):  # bad input: nothing was run
        return status
    return cli.main(["report", args.out]) or status


if __name__ == "__main__":
    sys.exit(main())
