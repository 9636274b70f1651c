"""The built-in roads (``scenario.road``) as SUMO plain XML, built with the pip package's
netconvert, and where SUMO's binaries are.

Built networks are cached by their parameters (a hash of the plain XML), so a batch builds each road
once; the build writes to a temporary name and renames, so parallel processes never read a half
file.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

from sumo_cavoid.scenario.road import EDGE_ID, Road, centreline

NETCONVERT_OPTIONS = (
    "--offset.disable-normalization", "true",  # keep the coordinates the geometry was written in
    "--no-turnarounds", "true",
    "--geometry.min-dist", "0.1",
    "--precision", "4",  # 0.1 mm shape points: the default 1 cm rounding makes the heading jitter
    "--no-warnings", "true",
)  # fmt: skip
SPEED_LIMIT_MPS = 50.0  # high enough that no lane limit caps a vehicle of the paper's scenarios


def plain_xml(road: Road) -> tuple[str, str]:
    """The plain-XML node and edge files of a built-in road."""
    shape = centreline(road)
    (x0, y0), (x1, y1) = shape[0], shape[-1]
    nodes = (
        "<nodes>\n"
        f'    <node id="start" x="{x0:.6f}" y="{y0:.6f}"/>\n'
        f'    <node id="end" x="{x1:.6f}" y="{y1:.6f}"/>\n'
        "</nodes>\n"
    )
    shape_text = " ".join(f"{x:.6f},{y:.6f}" for x, y in shape)
    edges = (
        "<edges>\n"
        f'    <edge id="{EDGE_ID}" from="start" to="end" numLanes="{road.lanes}" '
        f'width="{road.lane_width_m:g}" speed="{SPEED_LIMIT_MPS:g}" spreadType="center"\n'
        f'          shape="{shape_text}"/>\n'
        "</edges>\n"
    )
    return nodes, edges


def sumo_home() -> str:
    """SUMO's installation root: ``SUMO_HOME`` if it holds binaries, else the pip package's.

    Found lazily, never at import. (Importing libsumo sets ``SUMO_HOME`` to its data-only
    package, which has no ``bin/``: such a value is passed over.)
    """
    env = os.environ.get("SUMO_HOME")
    if env and (Path(env) / "bin").is_dir():
        return env
    import sumo  # the eclipse-sumo wheel's module

    return sumo.SUMO_HOME


def sumo_binary(name: str) -> str:
    """Path of a SUMO binary (``sumo``, ``sumo-gui``, ``netconvert``) from the pip package."""
    path = Path(sumo_home()) / "bin" / name
    return str(path) if path.exists() else name


def sumo_env() -> dict[str, str]:
    return {**os.environ, "SUMO_HOME": sumo_home()}


def cache_dir() -> Path:
    root = os.environ.get("SUMO_CAVOID_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "sumo_cavoid"
    )
    return Path(root) / "networks"


def build_network(road: Road, out_dir: Path | None = None, name: str | None = None) -> Path:
    """Return the path of the built ``.net.xml`` for ``road``, building it once if needed."""
    nodes, edges = plain_xml(road)
    key = hashlib.sha256("\n".join([nodes, edges, *NETCONVERT_OPTIONS]).encode()).hexdigest()[:16]
    out_dir = cache_dir() if out_dir is None else out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = name or f"{road.kind}-{key}"
    net = out_dir / f"{stem}.net.xml"
    if net.exists() and name is None:
        return net
    nod, edg = out_dir / f"{stem}.nod.xml", out_dir / f"{stem}.edg.xml"
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        tmp_nod, tmp_edg, tmp_net = (Path(tmp) / p.name for p in (nod, edg, net))
        tmp_nod.write_text(nodes)
        tmp_edg.write_text(edges)
        cmd = [
            sumo_binary("netconvert"),
            "--node-files", str(tmp_nod),
            "--edge-files", str(tmp_edg),
            "--output-file", str(tmp_net),
            *NETCONVERT_OPTIONS,
        ]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, env=sumo_env(), check=False)
        if done.returncode != 0:
            raise RuntimeError(f"netconvert failed: {done.stderr.strip() or done.stdout.strip()}")
        for tmp_path, final in ((tmp_nod, nod), (tmp_edg, edg), (tmp_net, net)):
            os.replace(tmp_path, final)
    return net


def build_plain(folder: Path, stem: str, out_dir: Path | None = None) -> Path:
    """``STEM.net.xml`` built by netconvert from the plain-XML ``STEM.nod.xml``, ``STEM.edg.xml``
    and (if there) ``STEM.con.xml`` in ``folder``, into ``out_dir`` (default ``folder``); kept
    while it is newer than its sources."""
    sources = [folder / f"{stem}.{kind}.xml" for kind in ("nod", "edg", "con")]
    sources = sources if sources[2].exists() else sources[:2]
    net = (out_dir or folder) / f"{stem}.net.xml"
    if net.exists() and net.stat().st_mtime_ns >= max(p.stat().st_mtime_ns for p in sources):
        return net
    cmd = [sumo_binary("netconvert"), "-n", str(sources[0]), "-e", str(sources[1]),
           *(["-x", str(sources[2])] if len(sources) > 2 else []),
           "-o", str(net), "--no-warnings", "true"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, env=sumo_env(), check=False)
    if done.returncode != 0:
        raise RuntimeError(f"netconvert failed: {done.stderr.strip() or done.stdout.strip()}")
    return net
