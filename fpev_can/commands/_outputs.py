"""Checks of a command's outputs and durations before it does any work (exit code 2).

A ``--out`` folder or a ``--log``/``--summary``/``--json`` file that cannot be written
(it is a file where a folder is wanted, or the other way round, it lies under a file, or
the folder is not writable) fails at once with the option named, not after minutes of
work or as a traceback. Durations must be positive and finite (0 or NaN ran forever).
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from pathlib import Path

from fpev_can.errors import FpevError


def positive_seconds(text: str) -> float:
    """argparse type: a duration in seconds, finite and > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text!r}")
    return value


def _writable_dir(path: Path, option: str, what: str) -> None:
    """``path`` is, or can be created as, a writable folder."""
    probe = path
    while not probe.exists():  # the nearest existing ancestor decides
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        if probe == path:
            raise FpevError(f"{option} {path}: {what} is a file, not a folder")
        raise FpevError(f"{option} {path}: {probe} is a file, not a folder")
    if probe.exists():  # by trying: root passes every access check, not every file system
        try:
            os.rmdir(tempfile.mkdtemp(prefix=".fpev-can-probe-", dir=probe))
        except OSError as exc:
            raise FpevError(f"{option} {path}: {probe} is not writable ({exc.strerror})") from None


def check_output_dir(path: Path | None, option: str) -> None:
    """Raise :class:`FpevError` now if ``path`` (a ``--out`` folder) cannot be written."""
    if path is not None:
        _writable_dir(Path(path), option, "it")


def check_output_file(path: Path | None, option: str) -> None:
    """Raise :class:`FpevError` now if the file ``path`` cannot be written."""
    if path is None:
        return
    path = Path(path)
    if path.is_dir():
        raise FpevError(f"{option} {path}: is a folder, not a file")
    if path.exists() and not os.access(path, os.W_OK):
        raise FpevError(f"{option} {path}: is not writable")
    _writable_dir(path.parent, option, "its folder")
