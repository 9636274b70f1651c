"""Crash-isolating process runner: jobs on at most N spawned processes, results through pipes.

libsumo holds one simulation per process, and a run can take its process down with it (libsumo
aborting, a plug-in calling ``os._exit``). So every job runs in a worker process, which hands its
result back through its own pipe; a worker whose pipe ends before the result came (end of file)
has died, and that one job fails with the worker's exit code while a fresh worker takes on the
rest. A worker lives on between jobs: a new process costs its imports (about 1.5 s) every time.

Workers are started ``spawn``: a forked child would inherit whatever libsumo or matplotlib state
the parent had. They ignore SIGINT: Ctrl-C reaches the whole process group, and the parent alone
answers it, by ending the workers and reporting the jobs they held as abandoned. A worker ends
with its parent whatever ends the parent (``kill -9`` included): on Linux the kernel kills it
(``PR_SET_PDEATHSIG``); elsewhere it notices that its parent changed (``getppid``) within a
second, and between jobs it sees its pipe close. Either way it leaves without a traceback.

A worker killed outright cannot remove its temporary files (SUMO's route and SSM files, in
``tempfile`` folders). So each worker's ``tempfile.tempdir`` (and ``TMPDIR``) is a folder of its
own inside one the parent made (``sumo_cavoid-workers-PID-*`` in the parent's temporary folder):
the parent removes a worker's folder when the worker ends, and the whole folder at the end; one
left by a parent that was itself killed is removed by the next runner on the same machine.
"""

from __future__ import annotations

import ctypes
import math
import multiprocessing
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from multiprocessing import connection as mp_connection
from pathlib import Path
from typing import Any, Generic, TypeVar

from sumo_cavoid.common import config

J = TypeVar("J")
R = TypeVar("R")


@dataclass(frozen=True)
class Finished(Generic[J, R]):
    """One job's end: its result, or why there is none."""

    job: J
    result: R | None
    error: str | None  # None: ``result`` is what the job returned

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass(frozen=True)
class _Reply:
    """What a worker sends back for one job."""

    result: Any
    error: str | None


@dataclass
class _Worker:
    process: Any  # multiprocessing's SpawnProcess
    pipe: mp_connection.Connection  # the parent's end; the child holds the only other one
    tmp: str  # its tempfile.tempdir, which the parent removes when it ends


SCRATCH_PREFIX = "sumo_cavoid-workers-"  # + the parent's pid + "-": the workers' temporary files


def run_isolated(
    fn: Callable[[J], R],
    jobs: Iterable[J],
    workers: int,
    on_finish: Callable[[Finished[J, R]], None],
    on_abandon: Callable[[J], None] | None = None,
) -> None:
    """Run ``fn(job)`` for every job on at most ``workers`` processes; ``on_finish`` each end.

    ``fn`` and the jobs must pickle (``fn`` a module-level function or a ``functools.partial``
    of one). ``on_finish`` is called in the parent, in the order jobs end; a job that raised or
    whose worker died gets ``error`` set. When this is interrupted (Ctrl-C), the workers are
    ended and ``on_abandon`` is called for each job they were running before it re-raises.
    """
    ctx = multiprocessing.get_context("spawn")
    waiting = deque(jobs)
    # plan()'s threads in each worker: its share of the CPUs among the workers that will run
    threads = max(cpus() // max(min(workers, len(waiting)), 1), 1)
    idle: list[_Worker] = []
    busy: dict[mp_connection.Connection, tuple[_Worker, J]] = {}
    _sweep_scratch()
    scratch = tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-")
    try:
        while waiting or busy:
            while waiting and len(busy) < workers:
                worker = idle.pop() if idle else _start(ctx, fn, scratch, threads)
                job = waiting.popleft()
                try:
                    worker.pipe.send(job)
                except (BrokenPipeError, ConnectionResetError):  # it died while idle
                    _end(worker)
                    waiting.appendleft(job)
                    continue
                busy[worker.pipe] = (worker, job)
            # readable: the reply arrived, or the worker ended without one (end of file)
            for pipe in mp_connection.wait(list(busy)):
                worker, job = busy.pop(pipe)
                try:
                    reply: _Reply = pipe.recv()
                except (EOFError, ConnectionResetError):
                    _end(worker)
                    died = f"worker died: exit code {worker.process.exitcode}"
                    on_finish(Finished(job, None, died))
                    continue
                idle.append(worker)
                on_finish(Finished(job, reply.result, reply.error))
    finally:
        for worker in idle:
            _end(worker, done=True)
        for worker, job in busy.values():  # only after an interrupt: stop the jobs in flight
            _end(worker)
            if on_abandon is not None:
                on_abandon(job)
        shutil.rmtree(scratch, ignore_errors=True)


def _sweep_scratch() -> None:
    """Remove the workers' folders of runners on this machine that were killed (their pid in
    the folder's name is no longer running)."""
    for folder in Path(tempfile.gettempdir()).glob(f"{SCRATCH_PREFIX}*-*"):
        pid = folder.name[len(SCRATCH_PREFIX) :].split("-", 1)[0]
        if pid.isdigit() and not _running(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # someone else's: running
        return True
    return True


def cpus(cgroup: Path = Path("/sys/fs/cgroup")) -> int:
    """The CPUs this process may use: those it may run on (its affinity: ``taskset``,
    ``docker --cpuset-cpus``), and no more than its cgroup's CPU quota (``docker --cpus``)
    allows, rounded up."""
    count = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    quota = _cpu_quota(cgroup)
    return max(min(count or 1, math.ceil(quota) if quota else count or 1), 1)


def _cpu_quota(cgroup: Path) -> float | None:
    """CPUs' worth of the cgroup's quota (v2 ``cpu.max``; v1 ``cpu.cfs_quota_us`` over
    ``cpu.cfs_period_us``), None without one."""
    try:
        quota, period = (cgroup / "cpu.max").read_text().split()[:2]
        return None if quota == "max" else int(quota) / int(period)
    except (OSError, ValueError):
        pass
    try:
        quota = int((cgroup / "cpu" / "cpu.cfs_quota_us").read_text())
        period = int((cgroup / "cpu" / "cpu.cfs_period_us").read_text())
    except (OSError, ValueError):
        return None
    return quota / period if quota > 0 and period > 0 else None


def _start(ctx, fn, scratch: str, threads: int) -> _Worker:
    receive, send = ctx.Pipe()
    tmp = tempfile.mkdtemp(dir=scratch)
    args = (fn, send, os.getpid(), tmp, threads)
    process = ctx.Process(target=_serve, args=args, daemon=True)
    if threading.current_thread() is threading.main_thread():
        # SIGINT ignored is inherited through exec; only the main thread may change handlers
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            process.start()
        finally:
            signal.signal(signal.SIGINT, previous)
    else:
        process.start()
    send.close()  # the child holds the only other end: end of file when it ends
    return _Worker(process, receive, tmp)


def _end(worker: _Worker, done: bool = False) -> None:
    """End ``worker``: asked to stop when ``done`` (it is between jobs), else terminated."""
    if done:
        try:
            worker.pipe.send(None)
        except OSError:
            pass
        worker.process.join(timeout=5.0)
    if worker.process.is_alive():
        worker.process.terminate()
    worker.process.join()
    worker.pipe.close()
    shutil.rmtree(worker.tmp, ignore_errors=True)  # what it could not remove (a kill)


PR_SET_PDEATHSIG = 1  # linux/prctl.h
PARENT_POLL_S = 0.5  # how often a worker without PR_SET_PDEATHSIG looks for its parent


def _die_with_parent(parent: int) -> None:
    """End this process when ``parent`` ends: the kernel's signal where there is one, and a
    thread that watches ``getppid`` (a process whose parent died is re-parented)."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):  # no libc to ask: the thread below still watches
            pass

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)  # at once: nobody is left to take a result, nor to read a traceback

    if os.getppid() != parent:  # it died before the signal was asked for
        os._exit(1)
    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _serve(fn, pipe, parent: int, tmp: str, threads: int) -> None:
    """A worker: run the jobs the parent sends, one at a time, until it sends None (or ends);
    its temporary files go to ``tmp``, which the parent removes; plan() solves in ``threads``
    threads, the worker's share of the CPUs, whatever the environment asks (more would
    oversubscribe them; docs/performance.md, "Threads")."""
    _die_with_parent(parent)
    tempfile.tempdir = os.environ["TMPDIR"] = tmp  # TMPDIR: for the programs it starts too
    os.environ[config.THREADS_VARIABLE] = str(threads)
    if (planner := sys.modules.get("sumo_cavoid.control.planner")) is not None:
        planner.set_threads(threads)
    while True:
        try:
            job = pipe.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if job is None:
            return
        try:
            reply = _Reply(fn(job), None)
        except Exception as e:  # the job fails, the worker goes on
            reply = _Reply(None, f"{type(e).__name__}: {e}")
        try:
            pipe.send(reply)
        except OSError:  # the parent is gone (BrokenPipeError): nobody to tell
            return
