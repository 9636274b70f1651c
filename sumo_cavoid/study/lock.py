"""One writer per output directory: the lock a ``batch``, ``run`` or ``reproduce`` holds on
``DIR`` while it writes there.

The lock is ``DIR/.sumo-cavoid.lock``, holding the writer's command, pid, host and start time
(for the message a second writer gets). What holds it is an exclusive ``flock`` on that file,
which the kernel releases however the writer ends (``kill -9`` included): a lock file that nobody
holds is stale, and the next writer takes it over. Where there is no ``flock`` (not POSIX) a lock
file whose process is no longer running on this host is stale.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sumo_cavoid.scenario import ScenarioError

try:
    import fcntl
except ImportError:  # not POSIX
    fcntl = None  # type: ignore[assignment]

LOCK_FILE = ".sumo-cavoid.lock"
_WHAT = {"batch": "batch", "run": "run", "reproduce": "reproduction"}  # command -> a noun


def _what(holder: dict[str, Any]) -> str:
    return _WHAT.get(holder.get("command"), "batch")  # a lock without one is a batch's


def describe(holder: dict[str, Any]) -> str:
    started = holder.get("started")
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(started)) if started else "?"
    return f"pid {holder.get('pid', '?')} on {holder.get('host', '?')}, since {when}"


def took_over(out_dir: Path, holder: dict[str, Any]) -> str:
    """The note printed when the stale lock ``holder`` of ``out_dir`` was taken over."""
    return (
        f"note: {out_dir}: lock: took over the lock of a {_what(holder)} that is no longer "
        f"running ({describe(holder)})"
    )


def _record(command: str) -> dict[str, Any]:
    return {
        "command": command, "pid": os.getpid(), "host": socket.gethostname(), "started": time.time()
    }  # fmt: skip


def _read(fd: int) -> dict[str, Any]:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        holder = json.loads(os.read(fd, 4096) or b"{}")
    except (OSError, ValueError):
        return {}
    return holder if isinstance(holder, dict) else {}


def _refuse(out_dir: Path, holder: dict[str, Any]) -> ScenarioError:
    return ScenarioError(
        str(out_dir), "lock",
        f"another {_what(holder)} is writing here ({describe(holder)}); wait for it to end or "
        "stop it",
    )  # fmt: skip


@contextlib.contextmanager
def hold(out_dir: Path, command: str = "batch") -> Iterator[dict[str, Any] | None]:
    """Hold the lock of ``out_dir`` (created if need be) for the ``with`` block, as ``command``
    (``batch``, ``run`` or ``reproduce``: what a second writer is told holds it).

    Yields the record of a stale lock it took over (a writer that did not end cleanly), else
    None. Raises :class:`ScenarioError` (field ``lock``) when another writer holds it.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / LOCK_FILE
    fd = _acquire(out_dir, path) if fcntl is not None else _acquire_portable(out_dir, path)
    try:
        stale = _read(fd) or None
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(_record(command)).encode())
        yield stale
    finally:
        with contextlib.suppress(OSError):
            path.unlink()  # before the lock goes: a waiting batch then sees a new file
        os.close(fd)


def _acquire(out_dir: Path, path: Path) -> int:
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read(fd)
            os.close(fd)
            raise _refuse(out_dir, holder) from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # the holder removed this file as it ended: lock the new one


def _acquire_portable(out_dir: Path, path: Path) -> int:
    for _ in range(2):
        try:
            return os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            fd = os.open(path, os.O_RDONLY)
            holder = _read(fd)
            os.close(fd)
            if holder.get("host") != socket.gethostname() or _alive(holder.get("pid")):
                raise _refuse(out_dir, holder) from None
            path.unlink(missing_ok=True)
    raise _refuse(out_dir, {})


def _alive(pid: Any) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True
