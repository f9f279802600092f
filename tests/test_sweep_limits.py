"""Issue 12 items 9 and 10 (sweep): bounds that are not finite, huge grids, and workers
that outlive their parent."""

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from fpev_can.cli import main
from fpev_can.executors import TermAsInterrupt
from fpev_can.studies.sweep.spec import MAX_POINTS


def spec(tmp_path, grid: str):
    path = tmp_path / "spec.yaml"
    path.write_text(f"study: {{name: control}}\ngrid:\n  {grid}\n")
    return path


@pytest.mark.parametrize(
    ("grid", "reason"),
    [
        ("controller.pole_hz: {range: [0, 100000000]}", "100,000,001 points, more than"),
        ("controller.pole_hz: {linspace: [1, 20, 50000000]}", "50,000,000 points, more than"),
        ("controller.pole_hz: {range: [1, .nan]}", "must be finite numbers"),
        ("controller.pole_hz: {linspace: [1, .inf, 3]}", "must be finite numbers"),
        ("controller.pole_hz: {logspace: [-.inf, 1, 3]}", "must be finite numbers"),
    ],
)
@pytest.mark.parametrize("dry_run", [True, False])
def test_bad_grid_exits_2_before_any_work(tmp_path, capsys, grid, reason, dry_run):
    args = ["sweep", str(spec(tmp_path, grid)), "--out", str(tmp_path / "out")]
    assert main(args + (["--dry-run"] if dry_run else [])) == 2
    err = capsys.readouterr().err
    assert reason in err and "Traceback" not in err
    assert not (tmp_path / "out" / "points.jsonl").exists()


def test_product_of_grid_keys_is_bounded(tmp_path, capsys):
    n = int(MAX_POINTS**0.5) + 1
    grid = f"controller.pole_hz: {{linspace: [1, 20, {n}]}}\n  simulation.seed: {{range: [1, {n}]}}"
    assert main(["sweep", str(spec(tmp_path, grid)), "--dry-run"]) == 2
    assert f"{n * n:,} points" in capsys.readouterr().err


def test_sigterm_stops_a_sweep_as_ctrl_c_does():
    before = signal.getsignal(signal.SIGTERM)  # (an earlier test may have set one)
    with pytest.raises(KeyboardInterrupt), TermAsInterrupt():  # noqa: PT012
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # interrupted by the handler long before
    assert signal.getsignal(signal.SIGTERM) is before  # restored


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] not in "ZX"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux's")
def test_pool_workers_die_with_a_killed_parent(tmp_path):
    """SIGKILL to the sweep's process: its workers (busy on a point) die too (before: they
    ran on, holding stdout open, and a pipe to tee hung)."""
    script = textwrap.dedent("""
        import sys, time
        from fpev_can.executors import make_pool
        pool = make_pool(2)
        futures = [pool.submit(time.sleep, 60) for _ in range(2)]
        while len(pool._processes) < 2:
            time.sleep(0.01)
        time.sleep(0.5)  # the workers run their initializer and start the points
        print(" ".join(str(p) for p in pool._processes), flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in parent.stdout.readline().split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        parent.kill()
        parent.wait(10)
        end = time.monotonic() + 10
        while any(_alive(p) for p in pids) and time.monotonic() < end:
            time.sleep(0.05)
        assert not any(_alive(p) for p in pids)
    finally:
        parent.kill()
        for p in pids if "pids" in dir() else []:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, signal.SIGKILL)
