"""Where a run's steps go: the time series in memory, or streamed to CSV or Parquet in chunks.

The loop hands every step to each sink as one :class:`StepRows` (every vehicle on the road, in
SUMO's order). A sink keeps what the scenario's ``[output]`` table asks for (the logged steps and
vehicles) and writes it in chunks while the run goes, so a run's memory does not grow with its
duration (docs/outputs.md section 1).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import pandas as pd

from sumo_cavoid.scenario import Scenario

EGO_ID = "ego"

# Columns of controlled vehicles, in docs/outputs.md section 1's order, then this package's extras.
CONTROL_COLUMNS = (
    "target", "gap_m", "range_rate_mps", "d_des_m", "a_des_mps2", "throttle_pct", "brake_mpa",
    "ttc_s", "mode",
)  # fmt: skip
EXTRA_COLUMNS = ("target_lateral_m", "leader", "leader_gap_m")
BASE_COLUMNS = ("time_s", "vehicle", "lane", "x_m", "y_m", "speed_mps", "accel_mps2")
COLUMNS = BASE_COLUMNS + CONTROL_COLUMNS + EXTRA_COLUMNS
TEXT_COLUMNS = frozenset(("vehicle", "target", "mode", "leader"))
FLOAT_FORMAT = "%.10g"  # CSV numbers: 10 significant digits (docs/outputs.md section 1)
CHUNK_ROWS = 65_536  # rows gathered before a chunk is written (a Parquet row group)


# A step's columns other than the world's, as rows of two blocks (one array each per step):
# floats (NaN where a vehicle is not driven; time_s on every row) and texts (None likewise).
WORLD_COLUMNS = ("vehicle", "lane", "x_m", "y_m", "speed_mps", "accel_mps2")
FLOAT_ROWS = (
    "time_s", "gap_m", "range_rate_mps", "d_des_m", "a_des_mps2", "throttle_pct", "brake_mpa",
    "ttc_s", "target_lateral_m", "leader_gap_m", "leader_speed_mps",
)  # fmt: skip
TEXT_ROWS = ("target", "mode", "leader")


@dataclass(frozen=True)
class StepRows:
    """One step of a run: a row per vehicle on the road, and what the summary needs beside.

    The time series' columns (:data:`COLUMNS`, :attr:`columns`) are ``world`` (the
    :data:`WORLD_COLUMNS`) and the rows of ``floats`` (:data:`FLOAT_ROWS`, which end with the
    speed of each driven row's lane leader, NaN: none) and ``texts`` (:data:`TEXT_ROWS`), so
    that a step costs a few arrays, not one per column. ``driven`` marks the rows of vehicles a
    controller or SUMO's model drives (those with control columns), ``controlled`` the ego's row
    and those of vehicles a controller of this package drives; ``ego_row`` is -1 once the ego
    has left. The arrays may be shared with other steps: read them, never write them.
    """

    step: int
    time_s: float
    world: tuple[np.ndarray, ...]
    floats: np.ndarray
    texts: np.ndarray
    driven: np.ndarray
    controlled: np.ndarray
    ego_row: int

    @property
    def leader_speed_mps(self) -> np.ndarray:
        return self.floats[-1]

    @property
    def columns(self) -> dict[str, np.ndarray]:
        return columns(self.world, self.floats, self.texts)


def columns(world, floats, texts) -> dict[str, np.ndarray]:
    """The time series' columns, in order, of a step's (or a chunk's) three parts."""
    named = dict(zip(WORLD_COLUMNS, world, strict=True))
    named |= zip(FLOAT_ROWS, floats, strict=True)
    named |= zip(TEXT_ROWS, texts, strict=True)
    return {c: named[c] for c in COLUMNS}


class Sink(Protocol):
    """Where the loop puts each step; ``close`` is called once after the last one, with
    ``ok`` False when the run failed (a sink then writes nothing more)."""

    def step(self, rows: StepRows) -> None: ...

    def close(self, ok: bool = True) -> None: ...


class _Logged:
    """The rows a scenario's ``[output]`` logs: every ``log_every``-th step, chosen vehicles."""

    def __init__(self, scenario: Scenario) -> None:
        self.every = scenario.log_every
        self.vehicles = scenario.output.vehicles
        self.listed = None if isinstance(self.vehicles, str) else np.array(self.vehicles, object)

    def select(self, rows: StepRows) -> np.ndarray | None:
        """The mask of the step's logged rows (None: the step is not logged, or all of it)."""
        if self.vehicles == "all":
            return None
        if self.listed is not None:
            return np.isin(rows.world[0], self.listed)
        return rows.controlled

    def logs(self, rows: StepRows) -> bool:
        return not (rows.step % self.every or self.vehicles == "none")


class _Chunked:
    """Gathers the logged steps and hands their rows on ``CHUNK_ROWS`` at a time (``_write``)."""

    def __init__(self, scenario: Scenario) -> None:
        self.logged = _Logged(scenario)
        self.parts: list[tuple[StepRows, np.ndarray | None]] = []  # a step and its mask
        self.rows = 0
        self.started = False  # a first chunk (and a CSV header) was written

    def step(self, rows: StepRows) -> None:
        if not self.logged.logs(rows):
            return
        keep = self.logged.select(rows)
        self.parts.append((rows, keep))
        self.rows += len(rows.world[0]) if keep is None else int(np.count_nonzero(keep))
        if self.rows >= CHUNK_ROWS:
            self.flush()

    def flush(self) -> None:
        """Write what was gathered; the first flush writes even nothing (a header, a schema)."""
        if self.parts or not self.started:
            self._write(gather(self.parts))
        self.parts, self.rows = [], 0

    def _write(self, chunk: dict[str, np.ndarray] | None) -> None:
        raise NotImplementedError


def gather(parts: list[tuple[StepRows, np.ndarray | None]]) -> dict[str, np.ndarray] | None:
    """The columns of the logged rows of ``parts`` (None: no step)."""
    if not parts:
        return None
    world = [np.concatenate(c) for c in zip(*(r.world for r, _ in parts), strict=True)]
    floats = np.concatenate([r.floats for r, _ in parts], axis=1)
    texts = np.concatenate([r.texts for r, _ in parts], axis=1)
    if any(keep is not None for _, keep in parts):
        keep = np.concatenate([
            np.ones(len(r.world[0]), dtype=bool) if k is None else k for r, k in parts
        ])  # fmt: skip
        world, floats, texts = [w[keep] for w in world], floats[:, keep], texts[:, keep]
    return columns(world, floats, texts)


def frame(chunk: dict[str, np.ndarray] | None) -> pd.DataFrame:
    """The time series of ``chunk`` (columns, :func:`gather`) as a frame, columns in order."""
    if chunk is None:
        return pd.DataFrame(columns=list(COLUMNS))
    return pd.DataFrame({c: chunk[c] for c in COLUMNS})


class FrameSink(_Chunked):
    """The time series kept in memory (``frame`` once closed): for tests and small runs."""

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        self.kept: list[dict[str, np.ndarray]] = []
        self._frame: pd.DataFrame | None = None

    @property
    def frame(self) -> pd.DataFrame:
        """The time series; empty before a successful close (built then: a frame costs ms)."""
        if self._frame is None:
            self._frame = frame(None)
        return self._frame

    def _write(self, chunk):
        if chunk is not None:
            self.kept.append(chunk)

    def close(self, ok: bool = True) -> None:
        if ok:
            self.flush()
            kept = self.kept
            self._frame = frame(
                {c: np.concatenate([k[c] for k in kept]) for c in COLUMNS} if kept else None
            )
        self.kept = []


class CsvSink(_Chunked):
    """``timeseries.csv`` appended a chunk at a time, as ``DataFrame.to_csv`` writes it whole.

    The file is made in ``folder()`` when the first chunk is written: a run shorter than a
    chunk makes nothing until it has ended.
    """

    def __init__(self, scenario: Scenario, folder: Callable[[], Path]) -> None:
        super().__init__(scenario)
        self.folder = folder
        self.file = None

    def _write(self, chunk):
        if self.file is None:
            path = self.folder() / TIMESERIES["csv"]
            self.file = path.open("w", newline="", encoding="utf-8")
        frame(chunk).to_csv(self.file, index=False, header=not self.started,
                            float_format=FLOAT_FORMAT)  # fmt: skip
        self.started = True

    def close(self, ok: bool = True) -> None:
        try:
            if ok:
                self.flush()
        finally:
            if self.file is not None:
                self.file.close()


def parquet_schema():
    import pyarrow as pa

    return pa.schema(
        [
            (c, pa.string() if c in TEXT_COLUMNS else pa.int64() if c == "lane" else pa.float64())
            for c in COLUMNS
        ]
    )


class ParquetSink(_Chunked):
    """``timeseries.parquet``: one row group per chunk (pyarrow's ParquetWriter), the file made
    in ``folder()`` when the first one is written."""

    def __init__(self, scenario: Scenario, folder: Callable[[], Path]) -> None:
        super().__init__(scenario)
        self.folder = folder
        self.schema = parquet_schema()
        self.writer = None

    def _write(self, chunk):
        import pyarrow as pa
        import pyarrow.parquet as pq

        if self.writer is None:
            path = self.folder() / TIMESERIES["parquet"]
            self.writer = pq.ParquetWriter(path, self.schema, compression="zstd")

        arrays = [
            pa.array(chunk[c] if chunk is not None else [], type=f.type, from_pandas=True)
            for c, f in zip(COLUMNS, self.schema, strict=True)
        ]  # fmt: skip
        self.writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))
        self.started = True

    def close(self, ok: bool = True) -> None:
        try:
            if ok:
                self.flush()
        finally:
            if self.writer is not None:
                self.writer.close()


TIMESERIES = {"csv": "timeseries.csv", "parquet": "timeseries.parquet"}


def file_sink(scenario: Scenario, folder: Callable[[], Path]) -> CsvSink | ParquetSink:
    """The sink writing ``scenario``'s time series in its ``[output] format`` into ``folder()``
    (called when the first chunk is written)."""
    sink = CsvSink if scenario.timeseries_format == "csv" else ParquetSink
    return sink(scenario, folder)


def timeseries_path(folder: Path) -> Path | None:
    """A run folder's time series file (CSV or Parquet), or None."""
    return next((folder / n for n in TIMESERIES.values() if (folder / n).is_file()), None)


def read_columns(path: Path) -> list[str]:
    """The column names of a time series file, read from its header or schema alone."""
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return list(pq.read_schema(path).names)
    return list(pd.read_csv(path, nrows=0).columns)


def read(path: Path, columns: list[str] | None = None) -> pd.DataFrame:
    """A time series file (CSV or Parquet) as a frame: ``columns`` only, if given."""
    if path.suffix == ".parquet":
        return pd.read_parquet(path, columns=columns)
    return pd.read_csv(path, usecols=columns, low_memory=False)
