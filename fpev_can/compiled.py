"""Which modules are compiled with mypyc, and whether this process runs them compiled.

The per-cycle path (the functional core, the station and its receive checks, the plant of
the simulated car) can be built into C extensions by mypyc, from the very source files
that run interpreted: one source of truth, about three times faster. The build is on
request only (``FPEV_CAN_COMPILE=1`` at build time: ``make fast`` in place, ``make wheel``
for the vehicle PC; ``setup.py``); a plain install compiles nothing and needs no C
compiler, and every module then runs from its source. :func:`install` (called by
``fpev_can/__init__.py`` before anything else is imported) decides, once per process,
which of the two runs:

* no compiled build (a plain install): it looks for the shared library, finds none and
  returns; nothing else runs, nothing is hooked into the import system;
* ``FPEV_CAN_PURE=1`` in the environment with a build: every module runs from its source;
* a build whose sources differ from those it was compiled from is stale (a source was
  edited, checked out, pulled or copied since): the build records the SHA-256 of every
  source it compiled (:data:`BUILD_RECORD`, beside the shared library), and the sources'
  content is compared with it at start-up, never their file times (``cp -p``, ``rsync
  -a`` or ``tar x`` keep an edited file's old time). Then *all* of them run from source,
  with a warning, until the package is built again (``make fast``), since compiled
  modules call each other directly and cannot be mixed with interpreted ones;
* a build that lacks one of the modules runs them all from source too.

This file is also read by ``setup.py`` and, run as a script with ``--check``, by ``make
fast`` (is the build in place fresh?): it imports nothing from the package.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

#: The compiled sources, as globs relative to the repository (package ``__init__`` files
#: are left interpreted).
SOURCES = (
    "fpev_can/core.py",
    "fpev_can/physics/*.py",
    "fpev_can/estimation/*.py",
    "fpev_can/control/*.py",
    "fpev_can/safety.py",
    "fpev_can/canbus/frame_table.py",
    "fpev_can/canbus/rx.py",
    "fpev_can/canbus/tx_check.py",
    "fpev_can/nodes/station.py",
    "fpev_can/nodes/station_io.py",
    "fpev_can/nodes/station_checks.py",
    "fpev_can/vehicles/protocol.py",
    "fpev_can/vehicles/vehicle_frames.py",
    "fpev_can/vehicles/bound.py",
    "fpev_can/vehicles/integrity.py",
    "fpev_can/replay/engine.py",
    "fpev_can/replay/shadow.py",
)
#: At build time: compile the modules (``setup.py``; ``make fast``, ``make wheel``).
COMPILE_ENV = "FPEV_CAN_COMPILE"
#: At run time: run a compiled build's modules from their sources.
PURE_ENV = "FPEV_CAN_PURE"
#: mypyc's group: the shared library ``fpev_can__mypyc`` beside the package holds the code.
GROUP = "fpev_can"
PACKAGE_DIR = Path(__file__).resolve().parent
#: The build's record of what it compiled (written by ``setup.py`` beside the library):
#: each source's path and SHA-256.
BUILD_RECORD = f"{GROUP}__mypyc.sources.json"

log = logging.getLogger(__name__)

#: Why nothing runs compiled after a plain install.
NOT_BUILT = (
    f"the shared library {GROUP}__mypyc is not built (a plain install runs interpreted; "
    f"`make fast` or {COMPILE_ENV}=1 at install compiles the modules)"
)

#: Set by :func:`install`: whether the compiled modules are in use, and why not.
active = False
reason = "not decided yet"


def source_files(root: Path = PACKAGE_DIR.parent) -> list[Path]:
    """The compiled modules' source files under ``root``, sorted."""
    files = {p for pattern in SOURCES for p in root.glob(pattern) if p.name != "__init__.py"}
    return sorted(files)


def module_sources(root: Path = PACKAGE_DIR.parent) -> dict[str, Path]:
    """The compiled modules' dotted names and their source files."""
    return {".".join(p.relative_to(root).with_suffix("").parts): p for p in source_files(root)}


def _flag(name: str, environ: dict[str, str] | None) -> bool:
    value = (environ if environ is not None else os.environ).get(name, "")
    return value.strip().lower() in ("1", "true", "yes")


def pure_requested(environ: dict[str, str] | None = None) -> bool:
    """Whether ``FPEV_CAN_PURE`` asks for interpreted modules (1, true, yes)."""
    return _flag(PURE_ENV, environ)


def compile_requested(environ: dict[str, str] | None = None) -> bool:
    """Whether ``FPEV_CAN_COMPILE`` asks the build to compile the modules (1, true, yes)."""
    return _flag(COMPILE_ENV, environ)


def extension_of(source: Path) -> Path | None:
    """The compiled module built from ``source`` (next to it), if there is one."""
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        candidate = source.with_name(source.stem + suffix)
        if candidate.exists():
            return candidate
    return None


def library_of(root: Path) -> Path | None:
    """The group's shared library (the compiled code; each module's own is a shim)."""
    return extension_of(root / f"{GROUP}__mypyc.py")


def source_digests(root: Path = PACKAGE_DIR.parent) -> dict[str, str]:
    """The SHA-256 of each compiled module's source under ``root``, by relative path."""
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in source_files(root)
    }


def write_build_record(folder: Path, digests: dict[str, str]) -> None:
    """Record the sources a build compiled (``setup.py``, once the library is built)."""
    (folder / BUILD_RECORD).write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")


def orphan_sources(root: Path = PACKAGE_DIR.parent) -> dict[str, Path]:
    """Modules with an extension beside their source that SOURCES does not list: left by
    a build of other sources (a branch that compiled more modules). Imported as they are,
    they would ask the shared library for code it does not hold."""
    listed = set(module_sources(root).values())
    found: dict[str, Path] = {}
    for ext in sorted((root / "fpev_can").rglob("*")):
        suffix = next(
            (s for s in importlib.machinery.EXTENSION_SUFFIXES if ext.name.endswith(s)), ""
        )
        if not suffix:
            continue
        src = ext.with_name(ext.name[: -len(suffix)] + ".py")
        if src.exists() and src not in listed:
            found[".".join(src.relative_to(root).with_suffix("").parts)] = src
    return found


def why_not_compiled(root: Path = PACKAGE_DIR.parent) -> str | None:
    """None if every compiled module is there and was built from the sources there now
    (their content against the build's record), and no extension is left from another
    build; else why the modules must run from source."""
    library = library_of(root)
    if library is None:
        return NOT_BUILT
    for name, src in orphan_sources(root).items():
        return (
            f"{src.relative_to(root)} has an extension from another build ({name} is not "
            "compiled by this one): stale build: `make fast`"
        )
    for src in source_files(root):
        if extension_of(src) is None:
            return f"{src.relative_to(root)} is not compiled"
    try:
        built = json.loads((root / BUILD_RECORD).read_text())
    except (OSError, ValueError):
        return f"the build has no record of its sources ({BUILD_RECORD}): stale build"
    for path, digest in source_digests(root).items():
        if built.get(path) != digest:
            return f"{path} differs from the source it was compiled from (stale build: `make fast`)"
    return None


class _SourceFinder:
    """Finds the compiled modules' source files ahead of their extensions (a meta path
    finder: the import system asks it ``find_spec`` first)."""

    def __init__(self, sources: dict[str, Path]) -> None:
        self.sources = sources

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        src = self.sources.get(fullname)
        return None if src is None else importlib.util.spec_from_file_location(fullname, src)


def install() -> None:
    """Decide, once, whether the compiled modules run. Without a compiled build it only
    finds that the shared library is missing; with one that is stale (or with
    ``FPEV_CAN_PURE=1``) it routes the modules' imports to their source files, with a
    warning if the build is stale."""
    global active, reason
    if any(isinstance(f, _SourceFinder) for f in sys.meta_path):
        return
    root = PACKAGE_DIR.parent
    pure = pure_requested()
    if library_of(root) is None:  # a plain install: the sources are all there is
        active, reason = False, "FPEV_CAN_PURE is set" if pure else NOT_BUILT
        return
    why = "FPEV_CAN_PURE is set" if pure else why_not_compiled(root)
    active, reason = why is None, why or "compiled"
    if why is None:
        return
    if not pure:  # a build, stale or partial
        log.warning("%s: running the core interpreted until the package is rebuilt", why)
    sys.meta_path.insert(0, _SourceFinder({**module_sources(root), **orphan_sources(root)}))


def main(argv: Sequence[str]) -> int:
    """``--check``: whether the build beside these sources is fresh (exit 0) or why not
    (exit 1: ``make fast`` then builds)."""
    if list(argv) != ["--check"]:
        print("usage: python fpev_can/compiled.py --check", file=sys.stderr)
        return 2
    why = why_not_compiled()
    print(why or f"the compiled build is up to date ({library_of(PACKAGE_DIR.parent)})")
    return 0 if why is None else 1


if __name__ == "__main__":  # make fast
    sys.exit(main(sys.argv[1:]))
