"""Issue 12 items 9 and 13 (outside replay): bad configs, outputs and durations exit 2
with the reason, before any work, never with a traceback."""

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from fpev_can.cli import main

CONFIGS = {
    "binary": (b"\xff\xfe\x00\x01binary\x00\x80", "not UTF-8 text (byte 0xFF at offset 0)"),
    "latin-1": ("name: café\n".encode("latin-1"), "line 1: not UTF-8 text (byte 0xE9"),
    "deeply nested": (b"a: " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested too deeply"),
    "400-digit float": (
        b"vehicle:\n  mass_kg: " + b"9" * 400 + b"\n",
        "vehicle.mass_kg: must be a finite number, got an integer of 400",
    ),
    "400-digit int": (
        b"service:\n  timeout_cycles: " + b"9" * 400 + b"\n",
        "service.timeout_cycles: must be <= 10000, got an integer of 400",
    ),
    "no road": (b"scenario:\n  road: []\n", "scenario.road: needs at least one segment"),
    "5000-digit int": (
        b"name: x\nservice:\n  timeout_cycles: " + b"9" * 5000 + b"\n",
        "line 3: an integer of 5000 digits: not a number this reads",
    ),
}


@pytest.mark.parametrize("case", CONFIGS, ids=list(CONFIGS))
def test_bad_config_exits_2(case, tmp_path, capsys):
    data, reason = CONFIGS[case]
    cfg = tmp_path / "bad.yaml"
    cfg.write_bytes(data)
    assert main(["demo", "--config", str(cfg), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert reason in err and "Traceback" not in err


def test_utf8_bom_config_is_read(tmp_path):
    from fpev_can.config import load_config

    cfg = tmp_path / "bom.yaml"
    cfg.write_bytes(b"\xef\xbb\xbfname: with_bom\n")
    assert load_config(cfg).name == "with_bom"


def outputs(tmp_path: Path) -> dict[str, Path]:
    afile = tmp_path / "a_file"
    afile.write_text("x")
    folder = tmp_path / "a_folder"
    folder.mkdir()
    return {"file": afile, "under a file": afile / "sub" / "x.json", "folder": folder}


@pytest.mark.parametrize(
    ("args", "kind", "reason"),
    [
        (["demo", "--out", "{file}"], "file", "it is a file, not a folder"),
        (["demo", "--out", "{under a file}"], "under a file", "is a file, not a folder"),
        (["demo", "--log", "{folder}"], "folder", "is a folder, not a file"),
        (["demo", "--log", "{under a file}"], "under a file", "is a file, not a folder"),
        (
            ["run", "--interface", "virtual", "--duration", "0.01", "--summary", "{folder}"],
            "folder",
            "--summary",
        ),
        (
            ["run", "--interface", "virtual", "--duration", "0.01", "--log", "{under a file}"],
            "under a file",
            "--log",
        ),
        (
            ["sim", "--interface", "virtual", "--duration", "0.01", "--out", "{file}"],
            "file",
            "--out",
        ),
        (["paper", "--out", "{file}"], "file", "--out"),
        (["bench", "--json", "{folder}"], "folder", "--json"),
    ],
)
def test_unwritable_output_exits_2_before_any_work(args, kind, reason, tmp_path, capsys):
    paths = outputs(tmp_path)
    argv = [a.format(**{k: str(v) for k, v in paths.items()}) if "{" in a else a for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert reason in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "a_folder"]


def test_read_only_folder_exits_2():
    """An --out under a folder the user may not write: exit 2 naming it. Root writes
    anywhere, so as root the command runs as ``nobody`` (setpriv, util-linux)."""
    as_user = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]
    base = Path(tempfile.mkdtemp(prefix="fpev-ro-"))
    try:
        base.chmod(0o755)  # (mkdtemp's 0700 would keep nobody out of the parent too)
        ro = base / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        argv = [sys.executable, "-m", "fpev_can", "demo", "--out", str(ro / "out")]
        done = subprocess.run(
            (as_user if os.geteuid() == 0 else []) + argv,
            check=False,
            capture_output=True,
            text=True,
            timeout=120,
            env={**os.environ, "HOME": str(base), "MPLCONFIGDIR": str(base)},
        )
        assert done.returncode == 2, done.stderr
        assert f"{ro / 'out'}" in done.stderr and "is not writable" in done.stderr
        assert "Traceback" not in done.stderr and not (ro / "out").exists()
    finally:
        shutil.rmtree(base)


@pytest.mark.parametrize("command", ["demo", "sim", "replay"])
def test_a_folder_no_one_can_create_in_exits_2(command, capsys):
    """/proc takes no new folder, not even from root (whom every access check lets by):
    the check tries, before any work."""
    args = {"replay": ["replay", "tests/data/demo_lockstep.log"], "sim": ["sim", "-i", "virtual"]}
    assert main([*args.get(command, [command]), "--out", "/proc/fpev-can/out"]) == 2
    err = capsys.readouterr().err
    assert "--out /proc/fpev-can/out: " in err and "No such file or directory" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("command", ["demo", "run", "sim"])
@pytest.mark.parametrize("duration", ["0", "nan", "-1", "inf"])
def test_duration_must_be_positive_and_finite(command, duration, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--duration", duration])
    assert exc.value.code == 2
    assert "finite number of seconds > 0" in capsys.readouterr().err


def test_every_json_the_project_writes_is_strict(tmp_path):
    """summary.json of demo holds NaN figures where nothing was measured; they are written
    as null, never as the non-JSON literal NaN (jq and browsers refuse it)."""
    import json

    from fpev_can import jsonio

    text = jsonio.dumps({"a": float("nan"), "b": [1.0, float("inf")], "c": (2, -float("inf"))})
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": [2, None]}
    from fpev_can.cli import main

    assert main(["-q", "demo", "--duration", "0.05", "--out", str(tmp_path)]) == 0

    def refuse(name):
        raise ValueError(f"non-JSON literal {name} in summary.json")

    json.loads((tmp_path / "summary.json").read_text(), parse_constant=refuse)


def _huge_profile(tmp_path: Path) -> Path:
    from fpev_can.vehicles.profile import DEFAULT_PROFILE

    path = tmp_path / "car.yaml"
    path.write_text(DEFAULT_PROFILE.read_text() + "config:\n  vehicle.mass_kg: " + "9" * 5000)
    return path


def _fifo(tmp_path: Path) -> Path:
    path = tmp_path / "fifo.dbc"
    os.mkfifo(path)
    return path


def _oversized(tmp_path: Path) -> Path:
    from fpev_can.inputfiles import MAX_DBC_BYTES

    path = tmp_path / "big.dbc"
    with path.open("wb") as f:  # sparse: no disk used
        f.truncate(MAX_DBC_BYTES + 1)
    return path


@pytest.mark.parametrize(
    ("option", "make", "reason"),
    [
        ("--dbc", lambda tmp: Path("/dev/zero"), "/dev/zero: is a character device, not a regular"),
        ("--dbc", _fifo, "fifo.dbc: is a FIFO (named pipe), not a regular file"),
        ("--dbc", lambda tmp: tmp, ": is a folder, not a regular file"),
        ("--dbc", _oversized, "big.dbc: larger than 67,108,864 bytes"),
        ("--config", lambda tmp: Path("/dev/zero"), "/dev/zero: is a character device"),
        ("--vehicle", _fifo, "fifo.dbc: is a FIFO (named pipe)"),
        ("--vehicle", _huge_profile, "an integer of 5000 digits: not a number this reads"),
    ],
    ids=["dev-zero", "fifo", "folder", "oversized", "config-device", "profile-fifo", "huge-int"],
)
def test_inputs_that_never_end_exit_2(option, make, reason, tmp_path):
    """Read with a size bound, FIFOs and devices refused: exit 2 at once, never a hang or
    a memory exhaustion (a child process, so a regression times out instead of hanging)."""
    import subprocess
    import sys

    path = make(tmp_path)
    cmd = [sys.executable, "-m", "fpev_can", "-q", "run", "-i", "virtual", option, str(path)]
    proc = subprocess.run(
        [*cmd, "--duration", "0.01"], capture_output=True, text=True, timeout=120, check=False
    )
    assert proc.returncode == 2, proc.stderr
    assert reason in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
