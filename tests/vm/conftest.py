"""VM tests: real SocketCAN (vcan0) in a Debian kernel booted by virtme-ng, ONE boot per session.

When they run
    With ``CI=true`` or ``FPEV_VM_TEST=1`` (``make test-vm``). Otherwise every test in this
    folder is skipped at collection time: no boot, no prerequisite check, no delay.
    If they should run but something is missing (vng, qemu, kernel, busybox, can-utils):
    in CI the tests fail with the list; elsewhere they are skipped with it.

How a session works
    Each ``tests/vm/guest_<name>.sh`` is a *step*. The session fixture ``vm_session``
    boots one VM (``tests/vm/harness.py``: ``run_in_vm``) and runs in it, as root:
    ``tools/vcan-up.sh vcan0``, then every step the selected tests ask for
    (``@pytest.mark.vm_step("<name>")``), smoke first, then in name order. Each step
    runs under ``timeout`` (a ``# vm-timeout: <seconds>`` line in the script, default
    120) with ``$FPEV_STEP_OUT`` = ``<out>/steps/<name>/``, ``$FPEV_REPO``, and the
    venv's ``bin/`` first on PATH (``python`` and ``fpev-can`` are the project's). The
    host filesystem is read-only in there: a step writes everything (logs, captures,
    the ``--out`` of fpev-can commands) to ``$FPEV_STEP_OUT``. After the VM exits, the
    tests assert on those files: ``vm_session.step("<name>")`` gives the step's exit
    status, log and folder. ``<out>`` is ``$FPEV_VM_OUT`` or ``<repo>/vm-out``.

Adding the two-process fpev-can test (``sim`` and ``run`` in lockstep on vcan0)
    1. ``tests/vm/guest_lockstep.sh`` (the guest side). Python is ~20x slower in the
       VM (each fpev-can process needs ~10-15 s just to start), so keep the run short::

           #!/bin/bash
           # vm-timeout: 180
           set -euo pipefail
           out="$FPEV_STEP_OUT"
           candump -L vcan0 > "$out/candump.log" & dump=$!
           fpev-can sim --lockstep ... > "$out/sim.log" 2>&1 & sim=$!
           fpev-can run --lockstep ... > "$out/run.log" 2>&1
           wait "$sim"; sleep 0.5; kill "$dump"; wait "$dump" || true

    2. ``tests/vm/test_vm_lockstep.py`` (the host side)::

           import pytest

           pytestmark = [pytest.mark.vm, pytest.mark.vm_step("lockstep")]


           def test_lockstep_run(vm_session):
               step = vm_session.step("lockstep")
               step.check()  # fails with the step's log if rc != 0
               frames = (step.out / "candump.log").read_text().splitlines()
               ...

    The same boot then serves both steps (boot 20-50 s; keep the whole VM under ~5 min).
    ``FPEV_VM_TIMEOUT`` overrides the overall timeout (default: 180 s + the steps' own).
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import pytest

VM_DIR = Path(__file__).resolve().parent
REPO = VM_DIR.parents[1]
DEFAULT_STEP_TIMEOUT = 120.0
BOOT_ALLOWANCE = 180.0
_SUMMARY = pytest.StashKey[str]()


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() == "true"


def vm_tests_enabled() -> bool:
    return in_ci() or os.environ.get("FPEV_VM_TEST") == "1"


def vm_out_dir() -> Path:
    return Path(os.environ.get("FPEV_VM_OUT") or REPO / "vm-out").resolve()


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "vm_step(name): the VM test needs tests/vm/guest_<name>.sh run in the VM"
    )


def _in_vm_dir(item: pytest.Item) -> bool:
    return VM_DIR in Path(str(item.fspath)).resolve().parents


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    skip = (
        None
        if vm_tests_enabled()
        else pytest.mark.skip(
            reason="VM test (boots a Linux VM with vcan, ~1-3 min): runs with CI=true or "
            "FPEV_VM_TEST=1; run it with `make test-vm`"
        )
    )
    for item in items:
        if not _in_vm_dir(item):
            continue
        if item.get_closest_marker("vm") is None:
            item.add_marker(pytest.mark.vm)
        if skip is not None:
            item.add_marker(skip)


@dataclass(frozen=True)
class Step:
    name: str
    script: Path
    timeout_s: float


def discover_steps() -> dict[str, Step]:
    steps = {}
    for script in sorted(VM_DIR.glob("guest_*.sh")):
        name = script.stem[len("guest_") :]
        m = re.search(r"^#\s*vm-timeout:\s*([0-9.]+)", script.read_text(), re.M)
        steps[name] = Step(name, script, float(m.group(1)) if m else DEFAULT_STEP_TIMEOUT)
    return steps


def guest_driver(steps: list[Step]) -> str:
    """The one script the VM runs: vcan0 up, then each step with its own folder and rc."""
    q = shlex.quote
    lines = [
        "set -u",
        'steps="$FPEV_VM_OUT/steps"',
        'mkdir -p "$steps"',
        "setup_rc=0",
        't0=$(cut -d" " -f1 /proc/uptime)',
        f'{q(str(REPO / "tools" / "vcan-up.sh"))} vcan0 > "$steps/setup.log" 2>&1 || setup_rc=$?',
        'echo "$t0 $(cut -d" " -f1 /proc/uptime)" > "$steps/setup.times"',
        'echo "$setup_rc" > "$steps/setup.rc"',
        "run_step() {",
        '    local d="$steps/$1" t0 rc',
        '    mkdir -p "$d"',
        '    t0=$(cut -d" " -f1 /proc/uptime)',
        '    FPEV_STEP_OUT="$d" timeout -k 10 "$2" bash "$3" > "$d/log" 2>&1 < /dev/null',
        "    rc=$?",
        '    echo "$t0 $(cut -d" " -f1 /proc/uptime)" > "$d/times"',
        '    echo "$rc" > "$d/rc"',
        '    echo "step $1: exit $rc"',
        "    sync",
        "}",
    ]
    lines += [f"run_step {q(s.name)} {s.timeout_s:g} {q(str(s.script))}" for s in steps]
    lines.append('exit "$setup_rc"')
    return "\n".join(lines) + "\n"


@dataclass
class StepResult:
    name: str
    out: Path
    returncode: int | None  # None: the step never finished (VM died or timed out first)
    log: str
    seconds: float | None
    vm_report: str = ""

    def describe(self, tail: int = 60) -> str:
        status = (
            "did not finish"
            if self.returncode is None
            else "timed out in the guest"
            if self.returncode == 124
            else f"exit {self.returncode}"
        )
        text = [f"VM step {self.name}: {status}; files in {self.out}"]
        if self.log.strip():
            text += [
                f"--- {self.name}/log (last {tail} lines) ---",
                *self.log.rstrip().splitlines()[-tail:],
            ]
        if self.returncode is None and self.vm_report:
            text += ["--- VM ---", self.vm_report]
        return "\n".join(text)

    def check(self) -> None:
        """Fail the calling test, with the step's log, unless the step exited 0."""
        if self.returncode != 0:
            pytest.fail(self.describe(), pytrace=False)


@dataclass
class VmSession:
    out: Path
    result: object  # harness.VmResult
    steps_run: list[str] = field(default_factory=list)

    def _read(self, path: Path) -> str:
        try:
            return path.read_text(errors="replace")
        except OSError:
            return ""

    def setup_log(self) -> str:
        return self._read(self.out / "steps" / "setup.log")

    def step(self, name: str, must_finish: bool = True) -> StepResult:
        """The finished step ``name``; fails the test if it never finished."""
        if name not in self.steps_run:
            pytest.fail(
                f"VM step {name!r} was not run: is there a tests/vm/guest_{name}.sh, "
                f"and does the test carry @pytest.mark.vm_step({name!r})?",
                pytrace=False,
            )
        d = self.out / "steps" / name
        rc = self._read(d / "rc").strip()
        times = self._read(d / "times").split()
        seconds = float(times[1]) - float(times[0]) if len(times) == 2 else None
        step = StepResult(
            name,
            d,
            int(rc) if re.fullmatch(r"-?\d+", rc) else None,
            self._read(d / "log"),
            seconds,
            self.result.describe()
            + (
                "\n(set FPEV_VM_TIMEOUT=<seconds> to allow longer)" if self.result.timed_out else ""
            ),
        )
        if step.returncode is None and must_finish:
            pytest.fail(step.describe(), pytrace=False)
        return step


def _summary(session: VmSession) -> str:
    r = session.result
    boot = f"{r.boot_s:.0f} s" if r.boot_s is not None else "?"
    setup = (
        "ok"
        if r.returncode == 0
        else "FAILED"
        if r.returncode is not None
        else "timed out"
        if r.timed_out
        else "did not finish"
    )
    lines = [
        (
            f"VM: {r.elapsed:.0f} s in all (boot+shutdown {boot}), "
            f"vcan0 setup {setup}; files in {session.out}"
        )
    ]
    for name in session.steps_run:
        s = session.step(name, must_finish=False)
        status = "did not finish" if s.returncode is None else f"exit {s.returncode}"
        secs = f" in {s.seconds:.0f} s" if s.seconds is not None else ""
        lines.append(f"VM step {name}: {status}{secs}")
    return "\n".join(lines)


@pytest.fixture(scope="session")
def vm_session(request: pytest.FixtureRequest) -> VmSession:
    """Boot one VM for the whole session and run the selected tests' steps in it."""
    if not vm_tests_enabled():
        pytest.skip("VM tests are off: set FPEV_VM_TEST=1 or run `make test-vm`")
    from . import harness

    reason = harness.unavailable_reason()
    if reason:
        if in_ci():
            pytest.fail(f"CI=true but the VM test cannot run: {reason}", pytrace=False)
        pytest.skip(reason)

    available = discover_steps()
    wanted = sorted(
        {
            name
            for item in request.session.items
            for mark in item.iter_markers("vm_step")
            for name in mark.args
        },
        key=lambda n: (n != "smoke", n),
    )  # smoke first: it checks the bus itself
    steps = [available[n] for n in wanted if n in available]

    out = vm_out_dir()
    out.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(out / "steps", ignore_errors=True)
    timeout = float(
        os.environ.get("FPEV_VM_TIMEOUT") or BOOT_ALLOWANCE + sum(s.timeout_s + 15 for s in steps)
    )
    result = harness.run_in_vm(guest_driver(steps), out, timeout)
    session = VmSession(out, result, [s.name for s in steps])
    summary = _summary(session)
    (out / "summary.txt").write_text(summary + "\n")
    request.config.stash[_SUMMARY] = summary  # printed at the end of the run
    if result.returncode is not None and result.returncode != 0:
        pytest.fail(
            "VM setup failed: tools/vcan-up.sh vcan0 in the guest:\n" + session.setup_log(),
            pytrace=False,
        )
    return session


def pytest_terminal_summary(terminalreporter, exitstatus, config: pytest.Config) -> None:
    summary = config.stash.get(_SUMMARY, None)
    if summary:
        terminalreporter.write_sep("-", "VM")
        terminalreporter.write_line(summary)
