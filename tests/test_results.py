"""Writing outputs: checked before any run, atomic, and never at the cost of the user's files."""

from __future__ import annotations

import os

import pytest

from sumo_cavoid import cli
from sumo_cavoid.study import results
from tests.conftest import straight_scenario


def run_cli(*args: str) -> int:
    return cli.main(list(args))


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


def test_out_that_is_a_file_stops_every_command_before_it_runs(tmp_path, capsys):
    scenario = straight_scenario(tmp_path, "s", duration_s=5.0)
    grid = tmp_path / "grid.toml"
    grid.write_text('scenarios = ["s.toml"]\n')
    afile = tmp_path / "afile"
    afile.write_text("mine\n")
    for command in (
        ["run", str(scenario), "--out", str(afile)],
        ["batch", str(grid), "--out", str(afile)],
        ["reproduce", "--out", str(afile)],
        ["bench", "--quick", "--out", str(afile)],
    ):
        assert run_cli(*command) == 2, command
        assert one_line(capsys) == f"error: {afile}: --out: exists and is not a directory\n"
        assert afile.read_text() == "mine\n"
    assert run_cli("run", str(scenario), "--out", str(afile / "sub")) == 2
    assert one_line(capsys) == f"error: {afile / 'sub'}: --out: {afile} is not a directory\n"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_out_that_cannot_be_written(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    scenario = straight_scenario(tmp_path, "s", duration_s=5.0)
    assert run_cli("run", str(scenario), "--out", str(locked / "out")) == 2
    assert one_line(capsys) == f"error: {locked / 'out'}: --out: {locked} is not writable\n"


def test_a_directory_with_the_users_files_is_never_replaced(tmp_path, capsys):
    scenario = straight_scenario(tmp_path, "s", duration_s=5.0)
    out = tmp_path / "out"
    (out / "s").mkdir(parents=True)
    (out / "s" / "thesis.tex").write_text("chapter 1\n")
    assert run_cli("run", str(scenario), "--out", str(out)) == 2
    err = one_line(capsys)
    assert err.startswith(f"error: {out / 's'}: name: holds files this tool did not write")
    assert "thesis.tex" in err
    assert (out / "s" / "thesis.tex").read_text() == "chapter 1\n"
    assert sorted(p.name for p in (out / "s").iterdir()) == ["thesis.tex"]


def test_a_run_named_like_a_users_file_leaves_it_alone(tmp_path, capsys):
    # the scenario's name is that of a file in the output directory (here: the file itself)
    scenario = straight_scenario(tmp_path, "s", duration_s=5.0)
    text = 'name = "s.toml"\n' + scenario.read_text()
    scenario.write_text(text)
    assert run_cli("run", str(scenario), "--out", str(tmp_path)) == 2
    assert one_line(capsys) == (
        f"error: {scenario}: name: exists and is not a run directory (it is left as it is)\n"
    )
    assert scenario.read_text() == text
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_publish_dir_refuses_to_replace_foreign_files(tmp_path):
    """The same guard inside the writer, for runs that race (batch workers)."""
    final = tmp_path / "run"
    final.mkdir()
    (final / "notes.txt").write_text("keep\n")
    with pytest.raises(FileExistsError, match=r"notes\.txt"):
        results.publish_dir(final, lambda tmp: (tmp / "summary.json").write_text("{}"))
    assert (final / "notes.txt").read_text() == "keep\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary left


def test_publish_dir_replaces_an_earlier_run_whole(tmp_path):
    final = tmp_path / "run"
    results.publish_dir(final, lambda tmp: (tmp / "run.png").write_text("old"))
    results.publish_dir(final, lambda tmp: (tmp / "summary.json").write_text("{}"))
    assert sorted(p.name for p in final.iterdir()) == ["summary.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    mask = os.umask(0o22)
    os.umask(mask)
    assert final.stat().st_mode & 0o777 == 0o777 & ~mask  # not mkdtemp's private 0700


def test_report_of_a_directory_without_runs_writes_nothing(tmp_path, capsys):
    (tmp_path / "report.md").write_text("my notes\n")
    assert run_cli("report", str(tmp_path)) == 2
    assert one_line(capsys) == (
        f"error: {tmp_path}: holds no run outputs (no NAME/summary.json); nothing was written\n"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.md"]
    assert (tmp_path / "report.md").read_text() == "my notes\n"


@pytest.mark.sumo
def test_rerunning_replaces_the_earlier_run(tmp_path, capsys):
    scenario = straight_scenario(tmp_path, "s", duration_s=2.0, controller="sumo:ACC")
    out = tmp_path / "out"
    assert run_cli("run", str(scenario), "--out", str(out), "--no-figures") == 0
    first = (out / "s" / "timeseries.csv").stat().st_mtime_ns
    assert run_cli("run", str(scenario), "--out", str(out)) == 0
    assert (out / "s" / "timeseries.csv").stat().st_mtime_ns != first
    assert sorted(p.name for p in (out / "s").iterdir()) == ["run.png", "summary.json",
                                                              "timeseries.csv"]  # fmt: skip


def test_report_marks_damaged_runs_failed(tmp_path, capsys):
    for name, summary, series in (
        ("bad_json", "{not json", "time_s,vehicle\n0,ego\n"),
        ("empty_csv", "{}", ""),
        ("wrong_csv", "{}", "a,b\n1,2\n"),
    ):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(summary)
        (tmp_path / name / "timeseries.csv").write_text(series)
    assert run_cli("report", str(tmp_path)) == 0
    import pandas as pd

    table = pd.read_csv(tmp_path / "summary.csv").set_index("scenario")
    assert set(table.index) == {"bad_json", "empty_csv", "wrong_csv"}
    assert (table["status"] == "failed").all()
    assert table["error"].str.startswith("unreadable output").all()


def test_a_batch_run_that_failed_is_not_stood_in_for_by_an_older_directory(tmp_path, capsys):
    for name in ("good", "stale"):  # outputs of an earlier batch
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text('{"collisions": 0}')
        (tmp_path / name / "timeseries.csv").write_text("time_s,vehicle\n0,ego\n")
    (tmp_path / "summary.csv").write_text(
        "scenario,status,error\ngood,ok,\nstale,failed,RuntimeError: boom\n"
    )
    assert run_cli("report", str(tmp_path)) == 0
    import pandas as pd

    table = pd.read_csv(tmp_path / "summary.csv", keep_default_na=False).set_index("scenario")
    assert table.loc["good", "status"] == "ok"
    assert table.loc["stale", "status"] == "failed"
    assert table.loc["stale", "error"] == "RuntimeError: boom"


def test_a_dangling_link_as_out_is_bad_input(tmp_path, capsys):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "nowhere")
    scenario = straight_scenario(tmp_path, "s", duration_s=5.0)
    assert run_cli("run", str(scenario), "--out", str(link)) == 2
    assert one_line(capsys) == f"error: {link}: --out: exists and is not a directory\n"


def _run_outputs(out, *names: str) -> None:
    """Run folders as a run writes them (no SUMO needed to report on them)."""
    for name in names:
        (out / name).mkdir(parents=True)
        (out / name / "summary.json").write_text('{"collisions": 0}')
        (out / name / "timeseries.csv").write_text("time_s,vehicle\n0,ego\n")


def _files(folder) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize("name", ["report.md", "report.html"])
def test_report_leaves_the_users_report_alone(tmp_path, capsys, name):
    _run_outputs(tmp_path, "a")
    (tmp_path / name).write_text("MY OWN NOTES\n")
    before = _files(tmp_path)
    assert run_cli("report", str(tmp_path)) == 2
    assert one_line(capsys) == (
        f"error: {tmp_path / name}: file: exists and was not written by this tool (it is left "
        "as it is); move it away and run again\n"
    )
    assert _files(tmp_path) == before  # nothing written, the user's file included


def test_report_replaces_its_own_report(tmp_path, capsys):
    _run_outputs(tmp_path, "a")
    assert run_cli("report", str(tmp_path)) == 0
    _run_outputs(tmp_path, "b")
    assert run_cli("report", str(tmp_path)) == 0
    assert "\n| b | " in (tmp_path / "report.md").read_text()
    assert "<td>b</td>" in (tmp_path / "report.html").read_text()


def test_batch_and_reproduce_leave_the_users_tables_alone(tmp_path, capsys):
    straight_scenario(tmp_path, "s", duration_s=2.0)
    grid = tmp_path / "grid.toml"
    grid.write_text('scenarios = ["s.toml"]\n')
    out = tmp_path / "out"
    out.mkdir()
    for name, command in (
        ("summary.csv", ["batch", str(grid), "--out", str(out)]),
        ("claims.json", ["reproduce", "--out", str(out)]),
        ("report.html", ["reproduce", "--out", str(out)]),
    ):
        (out / name).write_text("my,data\n")
        assert run_cli(*command) == 2, command
        assert one_line(capsys).startswith(
            f"error: {out / name}: file: exists and was not written by this tool"
        )
        assert _files(out) == {name: b"my,data\n"}  # nothing ran, nothing was written
        (out / name).unlink()


@pytest.mark.sumo
def test_batch_replaces_its_own_summary_csv(tmp_path, capsys):
    straight_scenario(tmp_path, "s", duration_s=2.0, controller="sumo:ACC")
    grid = tmp_path / "grid.toml"
    grid.write_text('scenarios = ["s.toml"]\n')
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.csv").write_text("scenario,status,resumed,error\nold,ok,False,\n")
    assert run_cli("batch", str(grid), "--out", str(out), "--workers", "1") == 0
    assert (out / "summary.csv").read_text().splitlines()[1].startswith("s,ok,False,")


def test_an_empty_claims_list_is_the_tools_own_file_and_a_users_list_is_not(tmp_path):
    """claims.json with no claim is written as ``[]``: the tool's, so a rerun replaces it; a
    user's list of another shape is left alone."""
    own = tmp_path / "claims.json"
    results.write_json(own, [])
    assert results.own_file_problem(own) is None
    (tmp_path / "user").mkdir()
    users = tmp_path / "user" / "claims.json"
    users.write_text("[1, 2, 3]\n")
    assert "not written by this tool" in results.own_file_problem(users)
