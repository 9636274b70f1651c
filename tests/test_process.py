"""The crash-isolating process runner: one job's death or error fails that job alone."""

from __future__ import annotations

import os
from pathlib import Path

from sumo_cavoid.run.process import cpus, run_isolated


def job(x):
    """Doubles ``x`` and says which process did it; ``die`` ends its process, ``raise`` raises."""
    if x == "die":
        os._exit(3)
    if x == "raise":
        raise ValueError("bad")
    return 2 * x, os.getpid()


def test_a_dying_job_fails_alone_on_at_most_n_processes():
    ends = []
    run_isolated(job, [1, "die", 2, "raise", 3, 4], 2, ends.append)
    by_job = {e.job: e for e in ends}
    assert sorted(by_job, key=str) == sorted([1, "die", 2, "raise", 3, 4], key=str)
    assert [by_job[x].result[0] for x in (1, 2, 3, 4)] == [2, 4, 6, 8]
    assert all(by_job[x].ok for x in (1, 2, 3, 4))
    assert by_job["die"].error == "worker died: exit code 3" and by_job["die"].result is None
    assert by_job["raise"].error == "ValueError: bad" and not by_job["raise"].ok
    # two workers, one replaced after the death: at most three processes, none of them this one
    pids = {by_job[x].result[1] for x in (1, 2, 3, 4)}
    assert os.getpid() not in pids and len(pids) <= 3


def makes_temporaries_and_dies(kill: bool):
    """Makes a temporary folder as SUMO's launch does; SIGKILLs its own process when ``kill``."""
    import signal
    import tempfile

    folder = tempfile.TemporaryDirectory(prefix="sumo_cavoid-")
    (Path(folder.name) / "ssm.xml").write_text("<SSMLog/>")
    if kill:
        os.kill(os.getpid(), signal.SIGKILL)
    return folder.name  # its folder lives on until the worker collects it


def test_a_worker_killed_with_sigkill_leaves_no_temporary_folder(tmp_path, monkeypatch):
    import signal
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the parent's, and so the workers'
    ends = []
    run_isolated(makes_temporaries_and_dies, [False, True, False], 1, ends.append)
    by_job = {e.job: e for e in ends}
    assert by_job[True].error == f"worker died: exit code {-signal.SIGKILL}"
    assert by_job[False].ok and Path(by_job[False].result).is_relative_to(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_the_workers_folder_of_a_killed_runner_is_removed_by_the_next(tmp_path, monkeypatch):
    import subprocess
    import sys
    import tempfile

    from sumo_cavoid.run.process import SCRATCH_PREFIX

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    dead = tmp_path / f"{SCRATCH_PREFIX}{int(gone.stdout)}-abc"
    (dead / "w1" / "sumo_cavoid-x").mkdir(parents=True)
    running = tmp_path / f"{SCRATCH_PREFIX}{os.getppid()}-abc"  # a runner that still runs
    running.mkdir()
    run_isolated(job, [1], 1, lambda end: None)
    assert list(tmp_path.iterdir()) == [running]


def planner_threads(_job) -> int:
    from sumo_cavoid.control import planner

    return planner._THREADS[0]


def test_workers_plan_in_their_share_of_the_cpus_whatever_the_environment_asks(monkeypatch):
    """A worker per CPU plans in one thread each (threads inside each would oversubscribe
    the CPUs); a lone worker, or the one worker a single job needs, in as many threads as the
    process may use CPUs."""
    monkeypatch.setenv("SUMO_CAVOID_THREADS", "7")
    cpus = len(os.sched_getaffinity(0))
    for workers, jobs, expected in ((cpus, cpus, 1), (1, 1, cpus), (cpus, 1, cpus)):
        ends = []
        run_isolated(planner_threads, list(range(jobs)), workers, ends.append)
        assert [end.result for end in ends] == [expected] * jobs


def test_cpus_are_the_affinity_held_to_a_cgroup_quota(tmp_path):
    """``docker --cpus=1.5`` sets a quota, not an affinity: the planner's threads follow it
    (rounded up), in either cgroup version; no quota, or an unreadable one: the affinity."""
    mine = len(os.sched_getaffinity(0))
    v2, v1, none = tmp_path / "v2", tmp_path / "v1", tmp_path / "none"
    v2.mkdir()
    (v1 / "cpu").mkdir(parents=True)
    none.mkdir()
    (v1 / "cpu" / "cpu.cfs_quota_us").write_text("150000\n")
    (v1 / "cpu" / "cpu.cfs_period_us").write_text("100000\n")
    for text, expected in (("150000 100000\n", 2), ("50000 100000\n", 1), ("max 100000\n", mine)):
        (v2 / "cpu.max").write_text(text)
        assert cpus(v2) == min(mine, expected)
    assert cpus(v1) == min(mine, 2)
    (v1 / "cpu" / "cpu.cfs_quota_us").write_text("-1\n")  # v1's "no quota"
    assert cpus(v1) == mine
    assert cpus(none) == mine
