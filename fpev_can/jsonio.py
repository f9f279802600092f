"""Strict JSON for every file and line the project writes: NaN and infinities become null.

Python's ``json`` writes ``NaN``, which is not JSON (jq, browsers and most parsers refuse
it); every ``summary.json``, ``--json`` line and bench result goes through :func:`dumps`.
"""

from __future__ import annotations

import json
import math
from typing import Any


def finite(value: Any) -> Any:
    """``value`` with every float that is not finite replaced by None, recursively through
    dicts, lists and tuples (tuples become lists, as JSON has them)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


def dumps(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`finite` ``(value)``, refusing anything that is still not JSON."""
    return json.dumps(finite(value), allow_nan=False, **kwargs)
