"""The build's one step beyond pyproject.toml: the per-cycle modules compiled with mypyc.

Which modules: ``fpev_can/compiled.py`` (read here by path). ``FPEV_CAN_PURE=1`` at build
time installs them uncompiled (they then run interpreted, about three times slower), and so
does a machine without a C compiler (the extensions are optional).
"""

import importlib.util
from pathlib import Path

from setuptools import setup

HERE = Path(__file__).resolve().parent


def _compiled_policy():
    spec = importlib.util.spec_from_file_location("_fpev_compiled", HERE / "fpev_can/compiled.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _extensions():
    policy = _compiled_policy()
    if policy.pure_requested():
        return []
    from mypyc.build import mypycify

    sources = [str(p.relative_to(HERE)) for p in policy.source_files(HERE)]
    # mypyc type-checks with its own minimal configuration, not the lint settings
    extensions = mypycify(
        ["--config-file", str(HERE / "mypyc.ini"), *sources],
        opt_level="3",
        group_name=policy.GROUP,
    )
    for ext in extensions:  # no C compiler: the install goes on, the modules run interpreted
        ext.optional = True
    return extensions


setup(ext_modules=_extensions())
