"""The command line's other subcommands, end to end through cli.main."""

from __future__ import annotations

import json

import pytest

from sumo_cavoid import cli
from tests.conftest import straight_scenario


def test_report_of_a_missing_directory_is_bad_input(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nope")]) == 2
    assert (
        capsys.readouterr().err == f"error: {tmp_path / 'nope'}: not a directory of run outputs\n"
    )


@pytest.mark.sumo
def test_report_rebuilds_from_a_run_directory(tmp_path, capsys):
    out = tmp_path / "out"
    paths = [
        straight_scenario(tmp_path, f"s51_straight_const_ego{kmh}", duration_s=40.0, ego_kmh=kmh)
        for kmh in (72, 108)
    ]
    assert cli.main(["run", *map(str, paths), "--out", str(out), "--no-figures"]) == 0
    capsys.readouterr()
    assert cli.main(["report", str(out)]) == 0
    printed = capsys.readouterr().out
    assert (out / "report.html").read_text().count("data:image/png;base64") >= 1
    claims = json.loads((out / "claims.json").read_text())
    held = {c["id"] for c in claims if c["passed"]}
    assert "5.1-no-collision" in held and "5.1-settles" in held  # the 5.1 runs are there
    assert not any(i.startswith(("5.2", "5.3", "5.4")) for i in held)  # the rest are not
    not_run = [c for c in claims if not c["evaluated"]]
    assert not_run and all(c["id"].startswith(("5.2", "5.3", "5.4")) for c in not_run)
    assert all(not c["passed"] for c in not_run)  # never passed on absent evidence
    assert (
        f": {len(held)} of {len(claims)} claims hold ({len(not_run)} not run: their runs are "
        "missing)" in printed
    )
    no_collision = next(c for c in claims if c["id"] == "5.2-no-collision")
    assert "missing run(s)" in no_collision["measured"]
    assert "| not run |" in (out / "report.md").read_text()


@pytest.mark.sumo
def test_bench_quick_writes_its_tables(tmp_path, capsys):
    assert cli.main(["bench", "--quick", "--out", str(tmp_path)]) == 0
    bench = json.loads((tmp_path / "bench.json").read_text())
    assert {"controller", "sumo", "solver", "closed_loop", "ratios"} <= set(bench)
    assert "SLSQP" in (tmp_path / "bench.md").read_text()
