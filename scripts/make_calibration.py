"""Write the calibration tables (paper Fig. 10) from the NOMINAL vehicle model into the package.

Usage: ``python scripts/make_calibration.py [--check]``. The tables are the inverse of the
steady-state force balance of :data:`sumo_cavoid.control.vehicle.NOMINAL` (see
:func:`sumo_cavoid.control.calibration.build_calibration`); run it after changing that model
or the grid.
``--check`` writes nothing and exits 1 if the shipped files differ from what would be written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sumo_cavoid.control.calibration import build_calibration

OUT_DIR = Path(__file__).resolve().parent.parent / "sumo_cavoid" / "data" / "calibration"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare only, write nothing")
    args = parser.parse_args(argv)
    stale = []
    for name, text in build_calibration().csv_files().items():
        path = OUT_DIR / name
        current = path.read_text(encoding="utf-8") if path.exists() else None
        if current == text:
            continue
        stale.append(name)
        if not args.check:
            OUT_DIR.mkdir(parents=True, exist_ok=True)
            # newline="\n": the same bytes on every platform, so the drift test can compare.
            path.write_text(text, encoding="utf-8", newline="\n")
    if args.check and stale:
        print(f"stale calibration tables: {', '.join(stale)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
