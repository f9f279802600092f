"""Run a sweep's points on a local process pool or a Dask cluster, resumably.

Every finished point is appended as one JSON line to ``DIR/points.jsonl``, keyed by
:func:`fpev_can.studies.sweep.spec.point_key` (a hash of the study and the point's whole
resolved configuration). A rerun loads the file and runs only the points whose key is not
in it, so an interrupted sweep (Ctrl-C, a lost worker, a reboot) resumes where it stopped;
the table ``DIR/results.csv`` is written from the file in spec order once every point is
done.

The point function :func:`run_point` is pure (plain data in, plain data out), so the same
spec gives the same rows, bit for bit, whichever executor ran it.
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fpev_can.config import config_from_dict
from fpev_can.errors import FpevError
from fpev_can.executors import TermAsInterrupt, run_tasks
from fpev_can.studies.sweep.catalog import STUDIES
from fpev_can.studies.sweep.spec import Point, SweepSpec, format_value

log = logging.getLogger("fpev_can.sweep")

POINTS_FILE = "points.jsonl"
TABLE_FILE = "results.csv"
PARQUET_FILE = "results.parquet"


def run_point(study: dict, config: dict) -> dict:
    """One sweep point: the study's metrics for a plain-data configuration. Pure."""
    cfg = config_from_dict(config, "sweep point")
    return STUDIES[study["name"]].run(cfg, study)


@dataclass
class SweepResult:
    rows: list[dict]  # one per point, in spec order (done points only)
    ran: int  # points run by this call
    skipped: int  # points found done in points.jsonl
    failed: list[tuple[Point, str]] = field(default_factory=list)
    elapsed_s: float = 0.0
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # why a figure was not drawn


class PointStore:
    """``points.jsonl``: one finished point per line; survives an interrupted write."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.done: dict[str, dict] = {}
        self._load()

    def _load(self) -> None:
        if not self.path.exists():
            return
        raw = self.path.read_bytes()
        if raw and not raw.endswith(b"\n"):  # a write cut short: drop the partial line
            cut = raw.rfind(b"\n") + 1
            log.warning("%s: dropping an incomplete last line", self.path)
            with open(self.path, "r+b") as f:
                f.truncate(cut)
            raw = raw[:cut]
        bad = 0
        for line in raw.decode("utf-8", "replace").splitlines():
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                key, metrics = rec["key"], rec["metrics"]
                if not isinstance(metrics, dict):
                    raise TypeError
            except (ValueError, KeyError, TypeError):
                bad += 1
                continue
            self.done[key] = rec
        if bad:
            log.warning("%s: ignored %d unreadable line(s)", self.path, bad)

    def add(self, rec: dict) -> None:
        line = json.dumps(rec, separators=(",", ":"), allow_nan=True) + "\n"
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
        self.done[rec["key"]] = rec


class _DirLock:
    """An advisory lock on DIR so that two sweeps never append to one points.jsonl."""

    def __init__(self, out: Path) -> None:
        self.path = out / ".lock"
        self.fd: int | None = None

    def __enter__(self) -> _DirLock:
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock
            return self
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            self.fd = None
            raise FpevError(
                f"{self.path.parent}: another sweep is writing to this folder"
            ) from None
        return self

    def __exit__(self, *exc) -> None:
        if self.fd is not None:
            os.close(self.fd)


def table_row(spec: SweepSpec, point: Point, metrics: dict) -> dict:
    """Index, key, the swept keys' values and the study's metrics of one point.

    A swept value is the resolved config's (``5`` given for a float key reads ``5.0``), or
    the value as written when it is a list or mapping (road presets stay ``dry/ice@2``).
    """
    row: dict[str, Any] = {"point": point.index, "key": point.key}
    for k in spec.keys:
        v = point.config
        for part in k.split("."):
            v = v[part]
        if isinstance(v, (list, dict)):
            v = point.overrides[k]
        row[k] = format_value(v) if isinstance(v, (list, dict)) else v
    for name in STUDIES[spec.study["name"]].metrics:
        row[name] = metrics.get(name)
    return row


def write_table(rows: list[dict], out: Path) -> list[Path]:
    """``results.csv`` (floats written with repr, so they read back exactly) and, when
    pyarrow is installed, ``results.parquet``."""
    files = []
    path = out / TABLE_FILE
    tmp = path.with_suffix(".csv.tmp")
    cols = list(rows[0]) if rows else ["point", "key"]
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: repr(v) if isinstance(v, float) else v for k, v in r.items()})
    tmp.replace(path)
    files.append(path)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return files
    try:
        pq.write_table(pa.Table.from_pylist(rows), out / PARQUET_FILE)
    except (pa.ArrowException, ValueError, TypeError) as exc:
        log.warning("%s not written (%s); %s has the same table", PARQUET_FILE, exc, TABLE_FILE)
        return files
    files.append(out / PARQUET_FILE)
    return files


def _points_to_run(spec: SweepSpec, store: PointStore) -> tuple[dict[str, Point], int]:
    """The points of ``spec`` not yet in ``store``, one per key, in spec order; and how
    many distinct points are already done (logged)."""
    todo: dict[str, Point] = {}
    for p in spec.points:
        if p.key not in store.done:
            todo.setdefault(p.key, p)
    n_unique = len({p.key for p in spec.points})
    skipped = n_unique - len(todo)
    if skipped:
        log.info(
            "%s: %d of %d points already done, %d to run",
            store.path,
            skipped,
            n_unique,
            len(todo),
        )
    return todo, skipped


def _run_points(
    spec: SweepSpec,
    todo: dict[str, Point],
    store: PointStore,
    skipped: int,
    *,
    workers: int | None,
    scheduler: str | None,
    connect_timeout_s: float,
    progress: bool,
    on_result: Callable[[Point, dict], None] | None,
) -> tuple[int, list[tuple[Point, str]]]:
    """Run the points of ``todo`` (on the pool or the Dask scheduler) and add each result
    to ``store`` as it comes, with a progress bar; how many ran and which failed, why."""
    from tqdm import tqdm

    pending = list(todo.values())
    n_unique = len({p.key for p in spec.points})
    failed: list[tuple[Point, str]] = []
    ran = 0
    where, outcomes = run_tasks(
        run_point,
        [(p.key, (spec.study, p.config)) for p in pending],
        workers=workers or os.cpu_count() or 1,
        scheduler=scheduler,
        connect_timeout_s=connect_timeout_s,
        key_prefix="fpev-sweep",
    )
    log.info("running %d points on %s", len(pending), where)
    bar = tqdm(
        total=n_unique,
        initial=skipped,
        desc=spec.name,
        unit="pt",
        disable=None if progress else True,
        dynamic_ncols=True,
    )
    try:
        for key, metrics, err, dt in outcomes:
            p = todo[key]
            bar.update(1)
            if err is not None:
                failed.append((p, err))
                if len(failed) <= 5:
                    log.error("point %d (%s) failed: %s", p.index, p.label(), err)
                continue
            assert metrics is not None  # a point without an error has metrics
            store.add(
                {
                    "key": p.key,
                    "point": p.index,
                    "overrides": p.overrides,
                    "study": spec.study["name"],
                    "metrics": metrics,
                    "elapsed_s": round(dt, 6),
                }
            )
            ran += 1
            if on_result is not None:
                on_result(p, metrics)
    except KeyboardInterrupt:
        bar.close()
        log.warning(
            "interrupted: %d of %d points done, kept in %s; run the same command again to resume",
            len(store.done.keys() & todo.keys()) + skipped,
            n_unique,
            store.path,
        )
        raise
    finally:
        close = getattr(outcomes, "close", None)
        if close:
            close()
        bar.close()
    return ran, failed


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    connect_timeout_s: float = 20.0,
    progress: bool = True,
    plots: bool = True,
    on_result: Callable[[Point, dict], None] | None = None,
) -> SweepResult:
    """Run the points of ``spec`` not yet in ``out/points.jsonl``; write table and plots.

    ``workers`` sizes the local process pool (default ``os.cpu_count()``; 1 runs in this
    process); ``scheduler`` is a Dask scheduler address and replaces the pool. Ctrl-C stops
    the sweep and leaves ``out`` resumable (KeyboardInterrupt is re-raised).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with _DirLock(out), TermAsInterrupt():
        with contextlib.suppress(OSError):
            (out / "spec.yaml").write_text(spec.path.read_text())
        store = PointStore(out / POINTS_FILE)
        todo, skipped = _points_to_run(spec, store)
        failed: list[tuple[Point, str]] = []
        ran = 0
        if todo:
            ran, failed = _run_points(
                spec,
                todo,
                store,
                skipped,
                workers=workers,
                scheduler=scheduler,
                connect_timeout_s=connect_timeout_s,
                progress=progress,
                on_result=on_result,
            )
        if len(failed) > 5:
            log.error("... and %d more failed points", len(failed) - 5)

        rows = [
            table_row(spec, p, store.done[p.key]["metrics"])
            for p in spec.points
            if p.key in store.done
        ]
        files = write_table(rows, out)
        notes = ["no figure: no point is done"] if plots and not rows else []
        if plots and rows:
            from fpev_can.studies.sweep.plots import write_plots

            figures, notes = write_plots(spec, rows, out)
            files += figures
    return SweepResult(rows, ran, skipped, failed, time.monotonic() - t0, files, notes)
