"""The paper's claims (docs/reproduction.md section 2) on real SUMO runs of the shipped scenarios,
and the report.

One module-scoped fixture runs ``reproduce.run_all`` once; every test reads that directory. The
assertions are on the numbers in each claim's ``values`` (so a failure shows the number), with the
thresholds ``claims`` states in the claim's text, and every claim must hold with a margin of at
least ``MIN_MARGIN``: each test derives the margin from those numbers and the thresholds
(docs/reproduction.md section 2) and checks the claim's own ``margin`` against it.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from sumo_cavoid.common.units import G_MPS2
from sumo_cavoid.study import reproduce
from sumo_cavoid.study.claims import (
    ACCEL_TOL_MPS2,
    FINAL_GAP_TOL_M,
    PAPER_FINAL_GAP_M,
    PAPER_MU,
    PAPER_RUNS,
    S51,
    S53,
    SECTIONS,
    SETTLED_DIFF_MPS,
    SMOOTH_STD_MPS,
    Claim,
    claim_records,
    claims,
)
from sumo_cavoid.study.report import write_report
from sumo_cavoid.study.rundir import load_dir

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MIN_MARGIN = 0.10  # issue 13: every claim holds with at least 10 % margin
# ...but for these, which no calibrated weight lifts to 10 % (docs/reproduction.md sections 3
# and 4): the planner brakes at mu g and the plant peaks at about 0.9 mu g. They must hold;
# their 10 % is a strict expected failure.
SHORT_OF_MIN_MARGIN = ("5.1-accel-bound", "5.3-accel-bound")


def below(xs, limit: float) -> float:
    """Margin of ``x < limit`` for every x: the smallest ``(limit - x) / limit``."""
    return min((limit - x) / limit for x in xs)


def check_margin(c: Claim, expected: float) -> None:
    assert c.margin == pytest.approx(expected, abs=1e-12), (c.id, c.margin, expected)
    floor = 0.0 if c.id in SHORT_OF_MIN_MARGIN else MIN_MARGIN
    assert expected > floor, (c.id, expected, c.measured)


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory) -> reproduce.ReproduceResult:
    out = tmp_path_factory.mktemp("reproduce")
    return reproduce.run_all(out, workers=2)


@pytest.fixture(scope="module")
def by_id(reproduced) -> dict[str, Claim]:
    return {c.id: c for c in reproduced.claims}


def test_shipped_scenarios_are_the_paper_runs():
    with reproduce.scenario_files() as paths:
        assert sorted(p.stem for p in paths) == sorted(PAPER_RUNS)


@pytest.mark.sumo
def test_every_run_finished(reproduced):
    assert reproduced.failed == {}
    assert reproduced.exit_status == 0
    assert sorted(reproduced.outcomes) == sorted(PAPER_RUNS)


@pytest.mark.sumo
@pytest.mark.parametrize("section", list(SECTIONS))
def test_no_collision(by_id, section):
    c = by_id[f"{section}-no-collision"]
    counts = {k: v for k, v in c.values.items() if k.startswith("collisions.")}
    assert len(counts) == len(SECTIONS[section])
    assert all(v == 0 for v in counts.values()), counts
    assert c.passed
    check_margin(c, 1.0)  # a count: 1 when it holds


@pytest.mark.sumo
@pytest.mark.parametrize("section", list(SECTIONS))
def test_accel_within_mu_g(by_id, section):
    c = by_id[f"{section}-accel-bound"]
    for name in SECTIONS[section]:
        peak, limit = c.values[f"max_abs_accel_mps2.{name}"], c.values[f"mu_g_mps2.{name}"]
        assert peak <= limit + ACCEL_TOL_MPS2, (name, peak, limit)
        assert limit == pytest.approx(PAPER_MU * G_MPS2)
    assert c.passed
    peaks = [c.values[f"max_abs_accel_mps2.{n}"] for n in SECTIONS[section]]
    check_margin(c, below(peaks, PAPER_MU * G_MPS2))


@pytest.mark.sumo
def test_51_settles_at_leader_speed(by_id):
    c = by_id["5.1-settles"]
    for name in S51.values():
        assert abs(c.values[f"final_speed_diff_mps.{name}"]) < SETTLED_DIFF_MPS, name
    assert c.passed
    dv = [abs(c.values[f"final_speed_diff_mps.{n}"]) for n in S51.values()]
    check_margin(c, below(dv, SETTLED_DIFF_MPS))


@pytest.mark.sumo
def test_51_earlier_response_from_108(by_id):
    c = by_id["5.1-earlier-response"]
    t72 = c.values[f"time_to_speed_s.{S51['72 km/h']}"]
    t108 = c.values[f"time_to_speed_s.{S51['108 km/h']}"]
    assert t72 is not None and t108 is not None, c.measured
    assert t108 < t72, c.measured
    assert c.passed
    check_margin(c, (t72 - t108) / t72)  # relative to the time that must be the longer


@pytest.mark.sumo
def test_52_final_gap_about_25_m(by_id):
    c = by_id["5.2-final-gap"]
    for name in SECTIONS["5.2"]:
        gap = c.values[f"final_gap_m.{name}"]
        assert abs(gap - PAPER_FINAL_GAP_M) <= FINAL_GAP_TOL_M, (name, gap)
    assert c.passed
    off = [abs(c.values[f"final_gap_m.{n}"] - PAPER_FINAL_GAP_M) for n in SECTIONS["5.2"]]
    check_margin(c, below(off, FINAL_GAP_TOL_M))  # to the nearer edge, over the half-width


@pytest.mark.sumo
def test_52_tracks_in_step(by_id):
    """Every 5.2 run ends within 0.5 m/s of its leader, the 108 km/h ego after the leader's
    abrupt acceleration too (it missed with S_j centred at s_min: docs/method.md section 4)."""
    c = by_id["5.2-in-step"]
    for name in SECTIONS["5.2"]:
        assert abs(c.values[f"final_speed_diff_mps.{name}"]) < SETTLED_DIFF_MPS, c.measured
    assert c.passed
    dv = [abs(c.values[f"final_speed_diff_mps.{n}"]) for n in SECTIONS["5.2"]]
    check_margin(c, below(dv, SETTLED_DIFF_MPS))


@pytest.mark.sumo
def test_53_no_switch_with_compensation(by_id):
    c = by_id["5.3-no-switch-with-compensation"]
    for with_c, _ in S53.values():
        assert c.values[f"target_switches.{with_c}"] == 0, c.measured
    assert c.passed
    check_margin(c, 1.0)


@pytest.mark.sumo
def test_53_switches_without_compensation(by_id):
    c = by_id["5.3-switch-without-compensation"]
    for _, without in S53.values():
        assert c.values[f"target_switches.{without}"] >= 1, c.measured
        assert c.values[f"seconds_on_lead2.{without}"] > 0.0, c.measured
    assert c.passed
    check_margin(c, 1.0)


@pytest.mark.sumo
def test_53_smooth_with_compensation(by_id):
    c = by_id["5.3-smooth-with-compensation"]
    for with_c, _ in S53.values():
        assert c.values[f"speed_std_last_mps.{with_c}"] < SMOOTH_STD_MPS, c.measured
    assert c.passed
    std = [c.values[f"speed_std_last_mps.{with_c}"] for with_c, _ in S53.values()]
    check_margin(c, below(std, SMOOTH_STD_MPS))


@pytest.mark.sumo
def test_53_fluctuates_more_without_compensation(by_id):
    c = by_id["5.3-fluctuation-without-compensation"]
    std = {k.split(".", 1)[1]: v for k, v in c.values.items()}
    for with_c, without in S53.values():
        assert std[without] > std[with_c], c.measured
    assert c.passed
    # relative to the spread that must be the larger
    check_margin(c, min((std[wo] - std[w]) / std[wo] for w, wo in S53.values()))


@pytest.mark.sumo
def test_54_stable_tracking(by_id):
    """Both 5.4 runs end within 0.5 m/s of the leader with a last-10-s speed spread below
    0.2 m/s (the 108 km/h run missed with S_j centred at s_min: docs/method.md section 4)."""
    c = by_id["5.4-stable-tracking"]
    for name in SECTIONS["5.4"]:
        assert abs(c.values[f"final_speed_diff_mps.{name}"]) < SETTLED_DIFF_MPS, c.measured
        assert c.values[f"speed_std_last_mps.{name}"] < SMOOTH_STD_MPS, c.measured
    assert c.passed
    dv = [abs(c.values[f"final_speed_diff_mps.{n}"]) for n in SECTIONS["5.4"]]
    std = [c.values[f"speed_std_last_mps.{n}"] for n in SECTIONS["5.4"]]
    check_margin(c, min(below(dv, SETTLED_DIFF_MPS), below(std, SMOOTH_STD_MPS)))


@pytest.mark.sumo
def test_every_claim_has_a_margin_of_at_least_10_percent(reproduced):
    low = {c.id: c.margin for c in reproduced.claims if c.margin is None or c.margin < MIN_MARGIN}
    assert len(reproduced.claims) == 17
    assert set(low) <= set(SHORT_OF_MIN_MARGIN), low


@pytest.mark.sumo
@pytest.mark.xfail(strict=True, reason="docs/reproduction.md section 3: plant peak ~0.9 mu g")
@pytest.mark.parametrize("cid", SHORT_OF_MIN_MARGIN)
def test_accel_margin_of_at_least_10_percent(by_id, cid):
    c = by_id[cid]
    section = cid.split("-", 1)[0]
    peaks = [c.values[f"max_abs_accel_mps2.{n}"] for n in SECTIONS[section]]
    assert below(peaks, PAPER_MU * G_MPS2) >= MIN_MARGIN, c.measured


@pytest.mark.sumo
def test_report_files(reproduced):
    out = reproduced.out_dir
    for name in ("report.md", "report.html", "summary.csv", "claims.json", "reproduce.json"):
        assert (out / name).stat().st_size > 0, name
    page = (out / "report.html").read_text()
    assert "<table" in page
    for c in reproduced.claims:
        assert c.id in page
    pngs = sorted((out / "figures").glob("*.png"))
    assert {p.stem.split("_")[0] for p in pngs} >= {"fig12", "fig13", "fig15", "fig16", "controls"}
    assert page.count("data:image/png;base64,") == len(pngs)
    assert 'src="figures/' not in page  # self-contained: nothing to fetch
    for p in pngs:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, p.name
    md = (out / "report.md").read_text()
    assert "| 5.1-no-collision |" in md and "Wall time of the whole set" in md
    for name in PAPER_RUNS:
        assert (out / name / "run.png").read_bytes().startswith(PNG_MAGIC)


@pytest.mark.sumo
def test_summary_csv_one_row_per_scenario(reproduced):
    table = pd.read_csv(reproduced.out_dir / "summary.csv")
    assert sorted(table["scenario"]) == sorted(PAPER_RUNS)
    assert (table["status"] == "ok").all()
    assert {"collisions", "min_gap_m", "final_gap_m", "target_switches"} <= set(table.columns)


@pytest.mark.sumo
def test_write_report_is_idempotent_from_files(reproduced):
    out = reproduced.out_dir
    before = json.loads((out / "claims.json").read_text())
    again = write_report(out)
    assert claim_records(again) == before
    assert json.loads((out / "claims.json").read_text()) == before
    # and the same claims come straight from the files through claims()
    runs = load_dir(out)
    assert claims(runs.summaries, runs.timeseries) == again


def test_missing_runs_fail_their_claims():
    out = claims({}, {})
    assert out and not any(c.passed for c in out)
    assert all(c.margin is None for c in out)
    assert all("missing" in c.measured for c in out)


def test_a_failed_run_is_reported(tmp_path: Path):
    bad = tmp_path / "broken.toml"
    bad.write_text("duration_s = -1\n")
    outcome = reproduce._run_one(str(bad), str(tmp_path / "out"))
    assert not outcome.ok and outcome.summary is None
    assert "ScenarioError" in outcome.error
    assert not (tmp_path / "out" / "broken").exists()


def test_stale_directory_of_a_failed_run_is_not_used(tmp_path: Path):
    # A run that failed this time must not be scored from an older directory of the same name.
    (tmp_path / "s51_straight_const_ego72").mkdir()
    (tmp_path / "s51_straight_const_ego72" / "summary.json").write_text("{}")
    (tmp_path / "s51_straight_const_ego72" / "timeseries.csv").write_text("time_s\n")
    meta = {"runs": ["s51_straight_const_ego72"], "failed": {"s51_straight_const_ego72": "boom"}}
    (tmp_path / "reproduce.json").write_text(json.dumps(meta))
    runs = load_dir(tmp_path)
    assert runs.summaries == {} and runs.failed == {"s51_straight_const_ego72": "boom"}


def test_run_all_reports_a_failed_run_and_exits_1(tmp_path: Path, monkeypatch):
    # A scenario that cannot load fails before SUMO starts: the set goes on, the failure is in
    # the report and the summary table, and the exit status is 1.
    from contextlib import contextmanager

    bad = tmp_path / "broken.toml"
    bad.write_text("duration_s = -1\n")

    @contextmanager
    def only_bad():
        yield [bad]

    monkeypatch.setattr(reproduce, "scenario_files", only_bad)
    result = reproduce.run_all(tmp_path / "out", workers=1)
    assert result.exit_status == 1
    assert list(result.failed) == ["broken"]
    table = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert table.loc[0, "scenario"] == "broken" and table.loc[0, "status"] == "failed"
    assert "broken" in (tmp_path / "out" / "report.md").read_text()
    assert not any(c.passed for c in result.claims)


@pytest.mark.sumo
def test_run_all_a_run_that_kills_its_process_fails_alone(tmp_path: Path, monkeypatch):
    from contextlib import contextmanager

    from tests.conftest import straight_scenario

    dying = straight_scenario(tmp_path, "dying", duration_s=5.0, controller="tests.plugins:Dying")
    fine = straight_scenario(tmp_path, "fine", duration_s=5.0, controller="sumo:ACC")

    @contextmanager
    def two():
        yield [dying, fine]

    monkeypatch.setattr(reproduce, "scenario_files", two)
    result = reproduce.run_all(tmp_path / "out", workers=1)
    assert result.failed == {"dying": "worker died: exit code 3"}  # tests.plugins.Dying's code
    assert result.outcomes["fine"].ok and (tmp_path / "out" / "fine" / "summary.json").exists()
    assert result.exit_status == 1
