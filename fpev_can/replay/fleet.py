"""Many logs replayed independently: a process pool or a Dask cluster, one table.

``OUT/<log name>/`` holds each log's outputs (``summary.json``, ``replay.png``, and
``replay.csv`` if asked); the per-cycle results form one Parquet dataset partitioned by
log, ``OUT/cycles/log=<log name>/part-0.parquet``; ``OUT/fleet.parquet`` and
``OUT/fleet.csv`` have one row per log with every figure of its summary (a log that
failed is a row with its ``error``). A log whose ``summary.json`` carries the same
``fleet_key`` (log path, size and modification time, options, configuration, DBC) is
done: a rerun skips it, as ``fpev-can sweep`` resumes.
"""

from __future__ import annotations

import csv
import glob
import hashlib
import json
import logging
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from fpev_can.config import Config, config_from_dict, to_dict
from fpev_can.errors import FpevError
from fpev_can.executors import run_tasks
from fpev_can.replay.job import SUMMARY_FILE, ReplayOptions, replay_log

log = logging.getLogger("fpev_can.replay")

FLEET_PARQUET, FLEET_CSV, CYCLES_DIR = "fleet.parquet", "fleet.csv", "cycles"
#: Suffixes a folder's files must have to be taken as logs (``.gz`` of each too).
LOG_SUFFIXES = (".log", ".txt", ".candump", ".asc", ".blf", ".trc", ".csv", ".mf4", ".db")
_GLOB_CHARS = re.compile(r"[*?\[]")


def find_logs(args: list[str]) -> tuple[list[Path], bool]:
    """The logs named by paths, folders (their log files, recursively) and glob patterns,
    sorted per argument, duplicates dropped; and whether this is one log given by path."""
    found: list[Path] = []
    for arg in args:
        path = Path(arg)
        if path.is_dir():
            hits = sorted(p for p in path.rglob("*") if p.is_file() and _is_log_name(p))
            if not hits:
                raise FpevError(
                    f"{arg}: no log files in this folder "
                    f"({', '.join(LOG_SUFFIXES)}, or .gz of them)"
                )
        elif not path.exists() and _GLOB_CHARS.search(arg):
            hits = sorted(Path(p) for p in glob.glob(arg, recursive=True) if Path(p).is_file())
            if not hits:
                raise FpevError(f"{arg}: no file matches this pattern")
        else:
            hits = [path]
        found += hits
    logs = list(dict.fromkeys(found))
    single = len(args) == 1 and logs == [Path(args[0])]
    return logs, single


def _is_log_name(path: Path) -> bool:
    name = path.name.lower()
    name = name[:-3] if name.endswith(".gz") else name
    return name.endswith(LOG_SUFFIXES) and not name.startswith(".")


def log_names(logs: list[Path]) -> list[str]:
    """A folder name per log: its file name (characters outside ``[A-Za-z0-9._-]`` as
    ``_``), with a short hash of the full path where two logs share one."""
    base = [re.sub(r"[^A-Za-z0-9._-]", "_", p.name) or "log" for p in logs]
    counts = {b: base.count(b) for b in base}
    return [
        b if counts[b] == 1 else f"{b}-{hashlib.sha1(str(p.resolve()).encode()).hexdigest()[:8]}"
        for b, p in zip(base, logs, strict=False)
    ]


def fleet_key(
    path: Path, opts: ReplayOptions, config: dict, dbc: str | None, vehicle: str | None = None
) -> str:
    """What makes a log's result: the file (path, size, mtime), options, config, DBC and
    vehicle profile."""
    st = path.stat() if path.exists() else None
    ident = {
        "path": str(path.resolve()),
        "size": st.st_size if st else None,
        "mtime_ns": st.st_mtime_ns if st else None,
        "options": asdict(opts),
        "config": config,
        "dbc": dbc,
        "vehicle": vehicle,
    }
    return hashlib.sha1(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()


def replay_one(
    path: str,
    out: str,
    cycles_path: str,
    config: dict,
    dbc: str | None,
    vehicle: str | None,
    options: dict,
    key: str,
) -> dict:
    """A fleet worker's job: one log replayed into ``out`` with the vehicle profile at
    ``vehicle`` (None: the packaged FPEV4 bus); returns its summary."""
    from fpev_can.nodes.setup import load_protocol

    cfg = config_from_dict(config, "fleet replay")
    proto = load_protocol(cfg, dbc, vehicle)
    opts = ReplayOptions(**{**options, "cycles_path": cycles_path})
    return replay_log(path, cfg, proto, out, opts, annotate={"fleet_key": key})


def table_row(name: str, path: Path, summary: dict | None, error: str | None = None) -> dict:
    """One fleet row: the log, its error (or None), and every scalar figure of its summary
    (nested ones flattened with ``.``; fault counts per bit name)."""
    row: dict[str, Any] = {"log": name, "path": str(path), "error": error}
    if summary is None:
        return row
    for key, value in summary.items():
        if key in ("log", "bad_lines", "gaps", "outputs", "fleet_key", "faults_by_bit"):
            continue
        if key == "unknown_ids":
            row["unknown_id_count"] = len(value)
            row["unknown_frames"] = int(sum(value.values()))
        elif isinstance(value, dict):
            for k, v in value.items():
                if isinstance(v, dict):
                    row.update({f"{key}.{k}.{k2}": v2 for k2, v2 in v.items()})
                elif v is not None:
                    row[f"{key}.{k}"] = v
        else:
            row[key] = value
    for bit, count in summary.get("faults_by_bit", {}).items():
        row[f"fault_cycles.{bit}"] = count
    return row


@dataclass
class FleetResult:
    rows: list[dict]  # one per log, in the order given
    ran: int
    skipped: int
    failed: list[tuple[str, str]] = field(default_factory=list)  # (log name, error)
    files: list[Path] = field(default_factory=list)

    def shadow_failures(self) -> list[str]:
        """One line per log whose torque frames differed: log, cycle, first signal."""
        lines = []
        for r in self.rows:
            if r.get("error") or r.get("process_replay.all_matched") in (None, True):
                continue
            head = (
                f"{r['log']}: torque frames differ: {r.get('process_replay.matched')}/"
                f"{r.get('process_replay.recorded')} match"
            )
            cycle = r.get("process_replay.first_mismatch.index")
            if cycle is None:  # every pair matched: the counts differ
                lines.append(
                    f"{head}; {r.get('process_replay.replayed')} cycles replayed "
                    f"against {r.get('process_replay.recorded')} recorded"
                )
                continue
            lines.append(
                f"{head}; first at cycle {cycle} "
                f"(line {r.get('process_replay.first_mismatch.line')}), "
                f"first differing signal "
                f"{r.get('process_replay.first_mismatch.signal')}"
            )
        return lines

    def unusable(self) -> list[str]:
        return [r["log"] for r in self.rows if not r.get("error") and not r.get("frames_used")]


def run_fleet(
    logs: list[Path],
    cfg: Config,
    out: str | Path,
    opts: ReplayOptions,
    *,
    dbc: str | Path | None = None,
    vehicle: str | Path | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    connect_timeout_s: float = 20.0,
    progress: bool = True,
) -> FleetResult:
    """Replay every log not done yet into ``out``; write the fleet table."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = to_dict(cfg)
    dbc_s = str(dbc) if dbc is not None else None
    vehicle_s = str(Path(vehicle).resolve()) if vehicle is not None else None
    names = log_names(logs)
    summaries, tasks = _plan(names, logs, out, opts, config, dbc_s, vehicle_s)
    errors: dict[str, str] = {}
    skipped = len(logs) - len(tasks)
    if skipped:
        log.info(
            "%s: %d of %d logs already done, %d to replay", out, skipped, len(logs), len(tasks)
        )
    ran = 0
    if tasks:
        where, outcomes = run_tasks(
            replay_one,
            tasks,
            workers=workers or os.cpu_count() or 1,
            scheduler=scheduler,
            connect_timeout_s=connect_timeout_s,
            key_prefix="fpev-replay",
        )
        log.info("replaying %d logs on %s", len(tasks), where)
        bar = tqdm(
            total=len(logs),
            initial=skipped,
            desc="logs",
            unit="log",
            disable=None if progress else True,
            dynamic_ncols=True,
        )
        frames = sum(s.get("frames_read", 0) for s in summaries.values())
        try:
            for name, summary, err, _dt in outcomes:
                bar.update(1)
                if err is not None:
                    errors[name] = err
                    log.error("%s failed: %s", name, err)
                    continue
                summaries[name] = summary
                ran += 1
                frames += summary.get("frames_read", 0)
                bar.set_postfix(frames=f"{frames:,}")
        finally:
            close = getattr(outcomes, "close", None)
            if close:
                close()
            bar.close()
    rows = [
        table_row(name, path, summaries.get(name), errors.get(name))
        for name, path in zip(names, logs, strict=False)
    ]
    files = write_fleet_table(rows, out)
    return FleetResult(rows, ran, skipped, sorted(errors.items()), files)


def _plan(
    names: list[str],
    logs: list[Path],
    out: Path,
    opts: ReplayOptions,
    config: dict,
    dbc: str | None,
    vehicle: str | None,
) -> tuple[dict[str, dict], list[tuple[str, tuple]]]:
    """The summaries of the logs already done (same key) and a task for each other log."""
    options = {k: v for k, v in asdict(opts).items() if k != "cycles_path"}
    summaries: dict[str, dict] = {}
    tasks = []
    for name, path in zip(names, logs, strict=True):
        key = fleet_key(path, opts, config, dbc, vehicle)
        done = _done_summary(out / name, key)
        if done is not None:
            summaries[name] = done
            continue
        cycles = out / CYCLES_DIR / f"log={name}" / "part-0.parquet"
        args = (str(path), str(out / name), str(cycles), config, dbc, vehicle, options, key)
        tasks.append((name, args))
    return summaries, tasks


def _done_summary(folder: Path, key: str) -> dict | None:
    try:
        summary = json.loads((folder / SUMMARY_FILE).read_text())
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) and summary.get("fleet_key") == key else None


def write_fleet_table(rows: list[dict], out: Path) -> list[Path]:
    """``fleet.parquet`` and ``fleet.csv``: the union of the rows' columns, in first-seen
    order (a figure a log lacks is empty)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols: dict[str, None] = {}
    for r in rows:
        cols.update(dict.fromkeys(r))
    table = {c: [r.get(c) for r in rows] for c in cols}
    pq.write_table(pa.table({c: pa.array(v) for c, v in table.items()}), out / FLEET_PARQUET)
    tmp = out / (FLEET_CSV + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(cols), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: repr(v) if isinstance(v, float) else v for k, v in r.items()})
    tmp.replace(out / FLEET_CSV)
    return [out / FLEET_PARQUET, out / FLEET_CSV]


__all__ = ["FleetResult", "find_logs", "run_fleet", "table_row"]
