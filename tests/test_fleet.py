"""Replay at scale: streaming memory, many logs on a pool and on Dask, the shadow gate."""

from __future__ import annotations

import gc
import json
import os
import shutil
import tracemalloc
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from fpev_can.cli import main
from fpev_can.config import PACKAGE_DATA, load_config
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.replay import ReplayOptions, replay_log

FIXTURE = "demo_lockstep.log"  # 300 lockstep cycles of the packaged demo, 1921 frames


@pytest.fixture(scope="module")
def cfg():
    return load_config(PACKAGE_DATA / "fpev4_sawyer.yaml")


@pytest.fixture(scope="module")
def demo_lines(repo) -> list[str]:
    return (repo / "tests" / "data" / FIXTURE).read_text().splitlines()


def repeated_log(lines: list[str], times: int, path: Path) -> Path:
    """The demo traffic ``times`` times in a row, each copy 1 s later (a longer drive)."""
    with open(path, "w") as f:
        for k in range(times):
            for line in lines:
                stamp, rest = line.split(")", 1)
                f.write(f"({float(stamp[1:]) + k:.6f}){rest}\n")
    return path


def peak_bytes(
    log: Path, cfg, out: Path, chunk_bytes: int = 32 << 10, flush_cycles: int = 256
) -> tuple[int, dict]:
    proto = load_protocol(cfg)
    opts = ReplayOptions(csv=False, plot=False)
    replay_log(log, Setup(proto), out, opts)  # first use: imports, caches
    gc.collect()
    tracemalloc.start()
    try:
        summary = replay_log(
            log, Setup(proto), out, opts, chunk_bytes=chunk_bytes, flush_cycles=flush_cycles
        )
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak, summary


def test_peak_memory_does_not_grow_with_log_length(demo_lines, cfg, tmp_path):
    short = repeated_log(demo_lines, 3, tmp_path / "short.log")
    long = repeated_log(demo_lines, 12, tmp_path / "long.log")
    peak_short, s_short = peak_bytes(short, cfg, tmp_path / "s")
    peak_long, s_long = peak_bytes(long, cfg, tmp_path / "l")
    assert s_long["frames_read"] == 4 * s_short["frames_read"] == 12 * len(demo_lines)
    assert abs(s_long["cycles"] - 4 * s_short["cycles"]) <= 4  # the joins may merge a cycle
    # streamed: about the same peak; the whole log in one chunk: ~4x (the control)
    assert peak_long < 1.25 * peak_short, (peak_short, peak_long)
    whole_short, _ = peak_bytes(short, cfg, tmp_path / "ws", 1 << 20, 1 << 20)
    whole_long, _ = peak_bytes(long, cfg, tmp_path / "wl", 1 << 20, 1 << 20)
    assert whole_long > 2.5 * whole_short, (whole_short, whole_long)
    cycles = pq.read_table(tmp_path / "l" / "cycles.parquet")
    assert cycles.num_rows == s_long["cycles"]
    assert cycles.column("cycle").to_pylist() == list(range(s_long["cycles"]))


def test_chunked_replay_equals_one_chunk(demo_lines, cfg, tmp_path):
    """Chunk boundaries change nothing: same summary, same per-cycle table."""
    log = repeated_log(demo_lines, 2, tmp_path / "two.log")
    proto = load_protocol(cfg)
    opts = ReplayOptions(mode="shadow", csv=False, plot=False)
    small = replay_log(log, Setup(proto), tmp_path / "a", opts, chunk_bytes=4 << 10, flush_cycles=7)
    whole = replay_log(log, Setup(proto), tmp_path / "b", opts)
    drop = ("outputs",)
    assert {k: v for k, v in small.items() if k not in drop} == {
        k: v for k, v in whole.items() if k not in drop
    }
    assert pq.read_table(tmp_path / "a" / "cycles.parquet").equals(
        pq.read_table(tmp_path / "b" / "cycles.parquet")
    )


def fleet_folder(demo_lines: list[str], folder: Path) -> list[Path]:
    """20 logs: the demo drive cut at 20 different lengths, one in a subfolder."""
    folder.mkdir()
    (folder / "more").mkdir()
    logs = []
    for i in range(20):
        path = folder / ("more" if i == 7 else "") / f"drive_{i:02d}.log"
        path.write_text("\n".join(demo_lines[: 400 + 75 * i]) + "\n")
        logs.append(path)
    return logs


def test_fleet_on_a_pool_and_on_dask_gives_the_same_table(demo_lines, tmp_path, monkeypatch):
    """The pool with absolute paths, then a Dask cluster whose workers run in another
    folder than the client, given relative paths: the same table, every output in
    ``--out`` (none in the workers' folder), every path absolute."""
    distributed = pytest.importorskip("distributed")
    fleet_folder(demo_lines, tmp_path / "logs")
    pool = tmp_path / "pool"
    assert (
        main(
            [
                "-q",
                "replay",
                str(tmp_path / "logs"),
                "--out",
                str(pool),
                "--workers",
                "2",
                "--no-plot",
            ]
        )
        == 0
    )
    table = pq.read_table(pool / "fleet.parquet").to_pylist()
    assert len(table) == 20 and not any(r["error"] for r in table)
    assert [r["path"] for r in table] == sorted(r["path"] for r in table)
    assert all(Path(r["path"]).is_absolute() for r in table)
    assert len({r["frames_read"] for r in table}) == 20  # 20 different drives
    assert all(r["crc_errors"] == 0 and r["cycles"] > 50 for r in table)
    cycles = pq.read_table(pool / "cycles")  # partitioned by log
    assert set(cycles.column("log").to_pylist()) == {r["log"] for r in table}
    assert cycles.num_rows == sum(r["cycles"] for r in table)
    assert (pool / "drive_03.log" / "summary.json").exists()
    workers_dir = tmp_path / "workers"
    workers_dir.mkdir()
    monkeypatch.chdir(workers_dir)  # the worker processes start (and stay) here
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        monkeypatch.chdir(tmp_path)  # the client runs here, with relative paths
        code = main(
            [
                "-q",
                "replay",
                "logs/**/drive_*.log",
                "--out",
                "dask",
                "--scheduler",
                cluster.scheduler_address,
                "--no-plot",
            ]
        )
        where = distributed.Client(cluster).run(os.getcwd)
    assert code == 0
    assert set(where.values()) == {str(workers_dir)}  # the workers ran elsewhere
    assert list(workers_dir.iterdir()) == [] or all(
        p.name == "dask-scratch-space" for p in workers_dir.iterdir()
    )
    dask_out = tmp_path / "dask"
    assert pq.read_table(dask_out / "fleet.parquet").to_pylist() == table
    assert len(list((dask_out / "cycles").iterdir())) == 20
    assert json.loads((dask_out / "drive_07.log" / "summary.json").read_text())["outputs"] == [
        str(dask_out / "cycles" / "log=drive_07.log" / "part-0.parquet")
    ]


def test_failed_log_is_a_row_and_a_rerun_skips_the_done(demo_lines, tmp_path, capsys):
    logs = fleet_folder(demo_lines, tmp_path / "logs")[:4]
    for extra in sorted((tmp_path / "logs").rglob("drive_*.log"))[4:]:
        extra.unlink()
    broken = tmp_path / "logs" / "broken.log"
    broken.write_bytes(b"\x00\x01garbage\xff" * 100)
    out = tmp_path / "out"
    args = [
        "-q",
        "replay",
        str(tmp_path / "logs"),
        "--out",
        str(out),
        "--workers",
        "1",
        "--no-plot",
    ]
    assert main(args) == 1
    assert "broken.log: failed:" in capsys.readouterr().err
    rows = pq.read_table(out / "fleet.parquet").to_pylist()
    assert len(rows) == 5
    bad = [r for r in rows if r["log"] == "broken.log"]
    assert bad and "no CAN frames" in bad[0]["error"] and bad[0]["frames_read"] is None
    assert all(r["error"] is None and r["frames_used"] > 0 for r in rows if r is not bad[0])
    first = {
        r["log"]: json.loads((out / r["log"] / "summary.json").read_text())["fleet_key"]
        for r in rows
        if not r["error"]
    }
    assert main(args) == 1
    assert "4 already done" in capsys.readouterr().out.replace("replayed, ", "")
    assert pq.read_table(out / "fleet.parquet").to_pylist() == rows
    logs[0].write_text("\n".join(demo_lines[:900]) + "\n")  # a changed log runs again
    assert main(args) == 1
    assert "3 already done" in capsys.readouterr().out.replace("replayed, ", "")
    again = json.loads((out / "drive_00.log" / "summary.json").read_text())
    assert again["fleet_key"] != first["drive_00.log"]


def test_shadow_gate_over_a_folder_names_log_cycle_and_signal(repo, cfg, tmp_path, capsys):
    folder = tmp_path / "rec"
    folder.mkdir()
    src = repo / "tests" / "data" / FIXTURE
    for name in ("a.log", "b.log", "c.log"):
        shutil.copy(src, folder / name)
    assert (
        main(
            [
                "-q",
                "replay",
                str(folder),
                "--mode",
                "shadow",
                "--out",
                str(tmp_path / "ok"),
                "--workers",
                "1",
                "--no-plot",
            ]
        )
        == 0
    )
    # b.log: the 120th recorded torque command says 7 Nm more on FR (valid CRC)
    proto = load_protocol(cfg)
    lines = (folder / "b.log").read_text().splitlines()
    at = [i for i, ln in enumerate(lines) if " 020#" in ln][120]
    head, data = lines[at].split("#")
    values = list(proto.torque_message.decode(bytes.fromhex(data)))
    values[proto.torque_message.signal_index("TQ_FR")] += 7.0
    payload = [
        values[proto.torque_message.signal_index(n)] for n in proto.torque_message.payload_names
    ]
    counter = values[proto.torque_message.signal_index("COUNTER")]
    lines[at] = f"{head}#{proto.torque_message.encode_e2e(payload, counter).hex().upper()}"
    (folder / "b.log").write_text("\n".join(lines) + "\n")
    code = main(
        [
            "-q",
            "replay",
            str(folder),
            "--mode",
            "shadow",
            "--out",
            str(tmp_path / "gate"),
            "--workers",
            "1",
            "--no-plot",
        ]
    )
    err = capsys.readouterr().err
    assert code == 1
    assert "b.log: torque frames differ: 299/300 match; first at cycle 120" in err
    assert "first differing signal TQ_FR" in err and "a.log" not in err and "c.log" not in err
