"""Cells of the benchmark report table (:mod:`fpev_can.bench.table`): the row type, a
number cell and a target-met cell."""

from __future__ import annotations

from typing import Any

#: (figure, target, measured, baseline, ratio, met)
Row = tuple[str, str, str, str, str, str]


def cell(x: Any, fmt: str = "{:,.1f}") -> str:
    """``x`` formatted by ``fmt``; "-" for None (not measured)."""
    return "-" if x is None else fmt.format(x)


def met_cell(r: dict, key: str) -> str:
    """Whether the result ``r`` met the target ``key``: "yes", "NO", or "-" (no target)."""
    v = r.get("met", {}).get(key)
    return "-" if v is None else "yes" if v else "NO"
