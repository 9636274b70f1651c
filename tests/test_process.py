"""The crash-isolating process runner: one job's death or error fails that job alone."""

from __future__ import annotations

import os

from sumo_cavoid.run.process import run_isolated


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
