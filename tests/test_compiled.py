"""The compiled per-cycle modules (mypyc, fpev_can/compiled.py): built, used, and the same
bits as the interpreted source.

The tests that need a compiled build take it from the ``compiled_python`` fixture
(conftest.py): the build in place (`make fast`) or ``$FPEV_CAN_COMPILED_PYTHON`` (CI: the
wheel of `make wheel` in a venv of its own); without one they are skipped with the reason,
and under CI=true they fail.
"""

import importlib
import importlib.machinery
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from fpev_can import compiled

DEMO_LOG = Path(__file__).parent / "data" / "demo_lockstep.log"
#: A Python whose fpev_can runs compiled (CI: the wheel of `make wheel` in a venv of its
#: own, .ci/run).
COMPILED_PYTHON_ENV = "FPEV_CAN_COMPILED_PYTHON"


def compiled_state(python: str, *, pure: bool = False) -> tuple[bool, str, dict[str, str]]:
    """Whether ``python``'s fpev_can runs compiled (``FPEV_CAN_PURE`` set to ``pure``), why
    not, and the file each compiled module is loaded from (a child process; ``-P``: the
    package that Python has installed, not a checkout in the working directory)."""
    code = (
        "import importlib, json, fpev_can.compiled as c\n"
        "print(json.dumps([c.active, c.reason, "
        "{n: importlib.import_module(n).__file__ for n in c.module_sources()}]))"
    )
    env = {**os.environ, "FPEV_CAN_PURE": "1" if pure else "0"}
    cmd = [python, "-P", "-c", code]
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120, check=False)
    assert run.returncode == 0, f"{python}: {run.stderr[-2000:]}"
    active, reason, files = json.loads(run.stdout)
    return active, reason, files


@pytest.fixture(scope="module")
def compiled_python() -> str:
    """The Python that runs the compiled build: ``$FPEV_CAN_COMPILED_PYTHON``, else this one
    when it runs a fresh build in place (`make fast`). Without either the test is skipped
    with the reason, and fails under CI=true, where it must run."""
    given = os.environ.get(COMPILED_PYTHON_ENV)
    if given:
        active, reason, _ = compiled_state(given)
        if not active:
            pytest.fail(f"{COMPILED_PYTHON_ENV}={given} runs interpreted: {reason}")
        return given
    if compiled.active:
        return sys.executable
    why = f"needs a compiled build: {compiled.reason}; or {COMPILED_PYTHON_ENV}=<a Python with one>"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true: {why}", pytrace=False)
    pytest.skip(why)


def test_the_per_cycle_modules_run_compiled(compiled_python):
    """The compiled build has every listed module and runs them (a stale build in place
    names the file: `make fast` rebuilds)."""
    active, reason, files = compiled_state(compiled_python)
    assert active, reason
    assert set(files) == set(compiled.module_sources())
    for name, path in files.items():
        assert path is not None
        assert path.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES)), name


def test_the_list_covers_the_hot_path():
    names = set(compiled.module_sources())
    for name in (
        "fpev_can.core",
        "fpev_can.estimation.slip",
        "fpev_can.nodes.station",
        "fpev_can.canbus.rx",
        "fpev_can.replay.engine",
        "fpev_can.physics.vehicle",
    ):
        assert name in names
    assert not any(n.endswith("__init__") for n in names)


def _layout(root: Path, *, library: bool = True) -> list[Path]:
    """A fake package under ``root`` with every listed source, its extension and (with
    the library) the build's record of the sources."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    sources = [root / p.relative_to(compiled.PACKAGE_DIR.parent) for p in compiled.source_files()]
    for src in sources:
        src.parent.mkdir(parents=True, exist_ok=True)
        src.write_text(f"# {src.name}\n")
        src.with_name(src.stem + suffix).write_bytes(b"")
    if library:
        (root / f"{compiled.GROUP}__mypyc{suffix}").write_bytes(b"")
        compiled.write_build_record(root, compiled.source_digests(root))
    return sources


def test_a_fresh_build_is_used_a_stale_or_missing_one_is_not(tmp_path):
    sources = _layout(tmp_path)
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    assert compiled.why_not_compiled(tmp_path) is None
    core = next(s for s in sources if s.name == "core.py")
    core.write_text("# core.py, edited\n")
    os.utime(core, (1000, 1000))  # an old time, as cp -p, rsync -a or tar x leave it
    why = compiled.why_not_compiled(tmp_path)
    assert why is not None and "fpev_can/core.py" in why and "stale" in why
    core.write_text("# core.py\n")  # the compiled content again: fresh, whatever its time
    os.utime(core, (4_000_000_000, 4_000_000_000))
    assert compiled.why_not_compiled(tmp_path) is None
    core.with_name("core" + suffix).unlink()
    assert "fpev_can/core.py is not compiled" in str(compiled.why_not_compiled(tmp_path))


def test_an_extension_left_by_another_build_is_stale_and_its_module_runs_from_source(tmp_path):
    """A module this build does not compile but with an extension beside it (left by a
    build of a branch that compiled more): imported as it is, it would ask the shared
    library for code it does not hold, so the build is stale and the source is used."""
    _layout(tmp_path)
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    extra = tmp_path / "fpev_can" / "nodes" / "not_compiled_here.py"
    extra.write_text("# not in SOURCES\n")
    assert compiled.why_not_compiled(tmp_path) is None  # a source alone is fine
    extra.with_name(extra.stem + suffix).write_bytes(b"")
    why = str(compiled.why_not_compiled(tmp_path))
    assert "fpev_can/nodes/not_compiled_here.py" in why and "another build" in why
    assert compiled.orphan_sources(tmp_path) == {"fpev_can.nodes.not_compiled_here": extra}


def test_a_build_without_its_record_of_the_sources_is_stale(tmp_path):
    _layout(tmp_path)
    (tmp_path / compiled.BUILD_RECORD).unlink()
    assert "no record of its sources" in str(compiled.why_not_compiled(tmp_path))


def test_without_the_shared_library_nothing_runs_compiled(tmp_path):
    _layout(tmp_path, library=False)
    assert "fpev_can__mypyc is not built" in str(compiled.why_not_compiled(tmp_path))


def test_pure_is_asked_for_by_the_environment():
    assert compiled.pure_requested({"FPEV_CAN_PURE": "1"})
    assert compiled.pure_requested({"FPEV_CAN_PURE": " True "})
    assert not compiled.pure_requested({"FPEV_CAN_PURE": "0"})
    assert not compiled.pure_requested({})


@pytest.mark.parametrize("build", ["this", "compiled"])
def test_pure_runs_every_module_from_source(request, build):
    """FPEV_CAN_PURE=1: this Python's install (a plain one compiles nothing) and the
    compiled build run every module from its source."""
    python = sys.executable if build == "this" else request.getfixturevalue("compiled_python")
    active, reason, files = compiled_state(python, pure=True)
    assert not active and reason == "FPEV_CAN_PURE is set"
    assert files and all(f.endswith(".py") for f in files.values())


def _replay(python: str, out: Path, mode: str, pure: bool) -> dict:
    env = {**os.environ, "FPEV_CAN_PURE": "1" if pure else "0"}
    cmd = [python, "-P", "-m", "fpev_can", "replay", str(DEMO_LOG), "--mode", mode]
    cmd += ["--out", str(out), "--no-plot", "--no-progress"]
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, check=False)
    assert run.returncode == 0, run.stderr
    return json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("mode", ["estimate", "shadow"])
def test_compiled_and_interpreted_replays_agree_bit_for_bit(tmp_path, mode, compiled_python):
    """One source of truth: the compiled build and the source give the same cycles."""
    a = _replay(compiled_python, tmp_path / "compiled", mode, pure=False)
    b = _replay(compiled_python, tmp_path / "pure", mode, pure=True)
    for s in (a, b):
        s.pop("log", None), s.pop("outputs", None)
    assert a == b
    ta = pq.read_table(tmp_path / "compiled" / "cycles.parquet")
    tb = pq.read_table(tmp_path / "pure" / "cycles.parquet")
    assert ta.num_rows == tb.num_rows > 200
    assert ta.column_names == tb.column_names
    for name in ta.column_names:
        x, y = ta[name].to_numpy(), tb[name].to_numpy()
        if x.dtype.kind == "f":  # bit for bit, NaN where NaN
            assert np.array_equal(x.view(np.int64), y.view(np.int64)), name
        else:
            assert np.array_equal(x, y), name
