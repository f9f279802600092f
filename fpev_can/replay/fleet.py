"""Many logs replayed independently: a process pool or a Dask cluster, one table.

``OUT/<log name>/`` holds each log's outputs (``summary.json``, ``replay.png``, and
``replay.csv`` if asked); the per-cycle results form one Parquet dataset partitioned by
log, ``OUT/cycles/log=<log name>/part-0.parquet``; ``OUT/fleet.parquet`` and
``OUT/fleet.csv`` have one row per log (:mod:`~fpev_can.replay.fleet_table`; a log that
failed is a row with its ``error``). docs/fleet.md has the how-to and the schema.

Every path is made absolute on the client and checked there before any work is sent, so
a worker in another folder (or on another machine with the same shared storage) reads
and writes where the client says. A log is done when its ``summary.json`` carries the
same ``fleet_key``: a hash of the log's bytes, the profile's and the DBC's bytes, the
options and the configuration (a pipe is never done). A rerun replays the others, and
removes the outputs of logs no longer in the set. Each log is replayed into a staging
folder and swapped in whole when it is done; one that fails or runs past its time limit
leaves no partial output (its earlier outputs, for other inputs, are removed: the
dataset holds exactly the logs whose row has no error). The tables are written beside
the old ones and then swapped in.
"""

from __future__ import annotations

import glob
import hashlib
import json
import logging
import os
import re
import shutil
import socket
import stat
from dataclasses import asdict, dataclass, field
from pathlib import Path

from fpev_can import __version__, jsonio
from fpev_can.config import config_from_dict, to_dict
from fpev_can.errors import FpevError
from fpev_can.executors import run_tasks
from fpev_can.nodes.setup import Setup
from fpev_can.replay.fleet_table import FLEET_CSV, FLEET_PARQUET, table_row, write_fleet_table
from fpev_can.replay.job import SUMMARY_FILE, ReplayOptions, replay_log
from fpev_can.replay.source import LogTimeout

log = logging.getLogger("fpev_can.replay")

CYCLES_DIR = "cycles"
STAGING_DIR = ".fleet-staging"
#: Names a log's folder may not take: the fleet's own outputs beside them.
RESERVED_NAMES = frozenset({FLEET_PARQUET, FLEET_CSV, CYCLES_DIR, STAGING_DIR})
#: Suffixes a folder's files must have to be taken as logs (``.gz`` of each too).
LOG_SUFFIXES = (".log", ".txt", ".candump", ".asc", ".blf", ".trc", ".csv", ".mf4", ".db")
#: Seconds one log may take by default (``--log-timeout``).
LOG_TIMEOUT_S = 600.0
_GLOB_CHARS = re.compile(r"[*?\[]")
#: Files a log's folder holds (what a rerun may remove).
_OUTPUT_FILE = re.compile(
    r"(summary\.json|replay\.png|replay(_\d+bit)?\.csv|cycles_\d+bit\.parquet)"
)


def find_logs(args: list[str], out: Path | None = None) -> tuple[list[Path], bool]:
    """The logs named by paths, folders (their log files, recursively) and glob patterns,
    sorted per argument, duplicates dropped; and whether this is one log given by path.

    Files under ``out`` (the fleet's own outputs) are never taken from a folder or a
    pattern; naming one of them is an error when there is more than one log.
    """
    inside = _inside(out)
    found: list[Path] = []
    for arg in args:
        path = Path(arg)
        if path.is_dir():
            hits = sorted(p for p in path.rglob("*") if p.is_file() and _is_log_name(p))
            hits = [p for p in hits if not inside(p)]
            if not hits:
                raise FpevError(
                    f"{arg}: no log files in this folder "
                    f"({', '.join(LOG_SUFFIXES)}, or .gz of them"
                    + (f"; {out} is skipped, it is --out" if out is not None else "")
                    + ")"
                )
        elif not path.exists() and _GLOB_CHARS.search(arg):
            hits = sorted(Path(p) for p in glob.glob(arg, recursive=True) if Path(p).is_file())
            hits = [p for p in hits if not inside(p)]
            if not hits:
                raise FpevError(f"{arg}: no file matches this pattern (outside --out)")
        else:
            hits = [path]
        found += hits
    logs = list(dict.fromkeys(found))
    single = len(args) == 1 and logs == [Path(args[0])]
    if not single:
        for p in logs:
            if inside(p):
                raise FpevError(f"{p}: is inside --out {out}, where the fleet writes its outputs")
    return logs, single


def _inside(out: Path | None):
    """A test: is a path inside the folder ``out``?"""
    if out is None:
        return lambda p: False
    top = os.path.abspath(out)
    return lambda p: os.path.abspath(p).startswith(top + os.sep)


def _is_log_name(path: Path) -> bool:
    name = path.name.lower()
    name = name[:-3] if name.endswith(".gz") else name
    return name.endswith(LOG_SUFFIXES) and not name.startswith(".")


def log_names(logs: list[Path]) -> list[str]:
    """A folder name per log: its file name (characters outside ``[A-Za-z0-9._-]`` as
    ``_``), with a short hash of the full path where two logs share one or it is one of
    the fleet's own output names (:data:`RESERVED_NAMES`)."""
    base = [re.sub(r"[^A-Za-z0-9._-]", "_", p.name) or "log" for p in logs]
    counts = {b: base.count(b) for b in base}
    return [
        b
        if counts[b] == 1 and b not in RESERVED_NAMES and not b.startswith(".")
        else f"{b}-{hashlib.sha1(str(p.resolve()).encode()).hexdigest()[:8]}"
        for b, p in zip(base, logs, strict=True)
    ]


def file_digest(path: Path) -> str | None:
    """SHA-256 of a regular file's bytes; None for a pipe, FIFO or device."""
    if not stat.S_ISREG(path.stat().st_mode):
        return None
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def inputs_digest(dbc: Path, vehicle: Path | None) -> str:
    """What the profile and its DBC are: a hash of their bytes (and of this version)."""
    h = hashlib.sha256(__version__.encode())
    for p in (dbc, vehicle):
        h.update(b"\0" + (p.read_bytes() if p is not None else b"packaged profile"))
    return h.hexdigest()


def fleet_key(log_sha256: str | None, opts: ReplayOptions, config: dict, inputs: str) -> str:
    """What makes a log's result: its bytes, the options, the configuration, the profile
    and its DBC (``inputs``); a log without a digest (a pipe) gets a key of its own."""
    ident = {
        "log": log_sha256 or os.urandom(16).hex(),
        "options": {k: v for k, v in asdict(opts).items() if k != "cycles_path"},
        "config": config,
        "inputs": inputs,
    }
    return hashlib.sha1(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()


def replay_one(
    path: str,
    out: str,
    cycles_path: str,
    config: dict,
    dbc: str,
    vehicle: str | None,
    options: dict,
    ident: dict,
    time_limit_s: float | None,
) -> dict:
    """A fleet worker's job: one log replayed into a staging folder beside ``out`` and
    swapped in whole when it is done; returns its summary. ``ident`` holds the client's
    ``fleet_key``, ``log_sha256`` and ``inputs`` digest: a worker that sees another
    profile or DBC at the same paths refuses (the storage is not shared)."""
    from fpev_can.nodes.setup import load_setup

    where = socket.gethostname()
    for p in (path, dbc, vehicle, os.path.dirname(out)):
        if p is not None and not os.path.exists(p):
            raise FpevError(f"{p}: not found on worker {where}: every worker must see the files")
    if inputs_digest(Path(dbc), Path(vehicle) if vehicle else None) != ident["inputs"]:
        raise FpevError(f"the profile or DBC on worker {where} differs from the client's")
    setup = load_setup(
        config_from_dict(config, "fleet replay"),
        vehicle=vehicle,
        dbc=dbc,
        emulate_bits=options.get("emulate_bits"),
        emulate_cutoff_hz=options.get("emulate_cutoff_hz"),
    )
    final, cycles = Path(out), Path(cycles_path)
    stage = final.parent / STAGING_DIR / final.name
    shutil.rmtree(stage, ignore_errors=True)
    opts = ReplayOptions(**{**options, "cycles_path": str(stage / "cycles.parquet")})
    annotate = {"fleet_key": ident["fleet_key"], "log_sha256": ident["log_sha256"]}
    try:
        summary = replay_log(path, setup, stage, opts, annotate=annotate, time_limit_s=time_limit_s)
    except LogTimeout as exc:
        shutil.rmtree(stage, ignore_errors=True)
        raise LogTimeout(f"{exc} (--log-timeout {time_limit_s:g} s)") from None
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    summary["outputs"] = [
        str(cycles) if o == opts.cycles_path else str(final / Path(o).name)
        for o in summary["outputs"]
    ]
    (stage / SUMMARY_FILE).write_text(jsonio.dumps(summary, indent=2) + "\n")
    cycles.parent.mkdir(parents=True, exist_ok=True)
    os.replace(stage / "cycles.parquet", cycles)
    _swap_folder(stage, final)
    return summary


def _swap_folder(new: Path, final: Path) -> None:
    """Put folder ``new`` where ``final`` is, the old one removed."""
    old = new.with_name(new.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        os.replace(final, old)
    os.replace(new, final)
    shutil.rmtree(old, ignore_errors=True)


@dataclass
class FleetResult:
    rows: list[dict]  # one per log, in the order given
    ran: int
    skipped: int
    failed: list[tuple[str, str]] = field(default_factory=list)  # (log name, error)
    files: list[Path] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)  # logs no longer in the set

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


@dataclass
class _Plan:
    """What a fleet run does: the logs' names, the summaries of those done, the tasks."""

    names: list[str]
    summaries: dict[str, dict]
    tasks: list[tuple[str, tuple]]


def run_fleet(
    logs: list[Path],
    setup: Setup,
    out: str | Path,
    opts: ReplayOptions,
    *,
    dbc: str | Path | None = None,
    vehicle: str | Path | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    connect_timeout_s: float = 20.0,
    progress: bool = True,
    log_timeout_s: float | None = LOG_TIMEOUT_S,
) -> FleetResult:
    """Replay every log not done yet into ``out`` with ``setup`` (built from ``dbc`` and
    ``vehicle``, which each worker loads again: its configuration is sent, its emulated
    encoder is ``opts``'); write the fleet table.

    Paths are made absolute here and checked to exist before anything is sent.
    """
    from fpev_can.nodes.setup import dbc_path

    cfg = setup.cfg
    out = Path(os.path.abspath(out))
    logs = [Path(os.path.abspath(p)) for p in logs]
    missing = [str(p) for p in logs if not p.exists()]
    if missing:
        raise FpevError(f"file not found: {', '.join(missing[:5])}")
    vehicle_p = Path(os.path.abspath(vehicle)) if vehicle is not None else None
    dbc_p = Path(os.path.abspath(dbc_path(cfg, dbc, vehicle_p)))
    out.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(out / STAGING_DIR, ignore_errors=True)  # left by an interrupted run
    plan = _plan(logs, out, opts, to_dict(cfg), dbc_p, vehicle_p, log_timeout_s)
    skipped = len(logs) - len(plan.tasks)
    if skipped:
        log.info(
            "%s: %d of %d logs already done, %d to replay", out, skipped, len(logs), len(plan.tasks)
        )
    errors = _run(plan, out, workers, scheduler, connect_timeout_s, progress, len(logs))
    for name in errors:
        _remove_outputs(out, name)
    removed = _remove_stale(out, set(plan.names))
    shutil.rmtree(out / STAGING_DIR, ignore_errors=True)
    rows = [
        table_row(name, path, plan.summaries.get(name), errors.get(name))
        for name, path in zip(plan.names, logs, strict=True)
    ]
    files = write_fleet_table(rows, out)
    ran = len(plan.tasks) - len(errors)
    return FleetResult(rows, ran, skipped, sorted(errors.items()), files, removed)


def _plan(
    logs: list[Path],
    out: Path,
    opts: ReplayOptions,
    config: dict,
    dbc: Path,
    vehicle: Path | None,
    time_limit_s: float | None,
) -> _Plan:
    """The summaries of the logs already done (same key) and a task for each other log."""
    names = log_names(logs)
    inputs = inputs_digest(dbc, vehicle)
    options = {k: v for k, v in asdict(opts).items() if k != "cycles_path"}
    summaries: dict[str, dict] = {}
    tasks = []
    for name, path in zip(names, logs, strict=True):
        digest = file_digest(path)
        key = fleet_key(digest, opts, config, inputs)
        done = _done_summary(out, name, key)
        if done is not None:
            summaries[name] = done
            continue
        cycles = out / CYCLES_DIR / f"log={name}" / "part-0.parquet"
        ident = {"fleet_key": key, "log_sha256": digest, "inputs": inputs}
        where = (str(path), str(out / name), str(cycles))
        inputs_of = (config, str(dbc), str(vehicle) if vehicle else None, options, ident)
        tasks.append((name, (*where, *inputs_of, time_limit_s)))
    return _Plan(names, summaries, tasks)


def _run(
    plan: _Plan,
    out: Path,
    workers: int | None,
    scheduler: str | None,
    connect_timeout_s: float,
    progress: bool,
    total: int,
) -> dict[str, str]:
    """Run the plan's tasks; their summaries go into ``plan.summaries``; the errors."""
    from tqdm import tqdm

    errors: dict[str, str] = {}
    if not plan.tasks:
        return errors
    where, outcomes = run_tasks(
        replay_one,
        plan.tasks,
        workers=workers or os.cpu_count() or 1,
        scheduler=scheduler,
        connect_timeout_s=connect_timeout_s,
        key_prefix="fpev-replay",
    )
    log.info("replaying %d logs on %s", len(plan.tasks), where)
    bar = tqdm(
        total=total,
        initial=total - len(plan.tasks),
        desc="logs",
        unit="log",
        disable=None if progress else True,
        dynamic_ncols=True,
    )
    frames = sum(s.get("frames_read", 0) for s in plan.summaries.values())
    try:
        for name, summary, failure, _dt in outcomes:
            bar.update(1)
            err = failure
            if err is None and not (out / name / SUMMARY_FILE).exists():
                err = (
                    f"FpevError: the worker wrote {out / name} but this machine does not see "
                    "it: --out must be on storage the client and every worker share"
                )
            if err is not None:
                errors[name] = err
                log.error("%s failed: %s", name, err)
                continue
            plan.summaries[name] = summary
            frames += summary.get("frames_read", 0)
            bar.set_postfix(frames=f"{frames:,}")
    finally:
        close = getattr(outcomes, "close", None)
        if close:
            close()
        bar.close()
    return errors


def _done_summary(out: Path, name: str, key: str) -> dict | None:
    """The log's summary if it was replayed with ``key`` and its partition is there."""
    try:
        summary = json.loads((out / name / SUMMARY_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("fleet_key") != key:
        return None
    return summary if (out / CYCLES_DIR / f"log={name}" / "part-0.parquet").exists() else None


def _remove_outputs(out: Path, name: str) -> None:
    """Remove a log's folder (only the files a replay writes) and its partition."""
    shutil.rmtree(out / CYCLES_DIR / f"log={name}", ignore_errors=True)
    folder = out / name
    if not folder.is_dir():
        return
    for f in folder.iterdir():
        if f.is_file() and _OUTPUT_FILE.fullmatch(f.name):
            f.unlink()
    if not any(folder.iterdir()):
        folder.rmdir()


def _remove_stale(out: Path, names: set[str]) -> list[str]:
    """Remove the outputs of logs no longer in the set (their partitions, and their
    folders when a replay wrote them); the names removed."""
    stale = set()
    parts = out / CYCLES_DIR
    if parts.is_dir():
        stale |= {p.name[4:] for p in parts.iterdir() if p.name.startswith("log=")}
    for folder in out.iterdir():
        if folder.is_dir() and (folder / SUMMARY_FILE).exists():
            try:
                ours = "fleet_key" in json.loads((folder / SUMMARY_FILE).read_text())
            except (OSError, ValueError):
                ours = False
            if ours:
                stale.add(folder.name)
    stale -= names
    for name in sorted(stale):
        log.info("%s: no longer in the set of logs: its outputs removed", name)
        _remove_outputs(out, name)
    return sorted(stale)


__all__ = ["FleetResult", "LOG_TIMEOUT_S", "find_logs", "run_fleet", "table_row"]
