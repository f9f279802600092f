"""Real-time options for the controller process; each warns and carries on if refused."""

from __future__ import annotations

import gc
import logging
import os

log = logging.getLogger("fpev_can.realtime")

MCL_CURRENT, MCL_FUTURE = 1, 2


def apply_realtime(priority: int, cpu: int | None) -> list[str]:
    """SCHED_FIFO at ``priority``, CPU affinity, locked memory; return what was refused."""
    refused = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        log.info("SCHED_FIFO priority %d", priority)
    except (PermissionError, OSError, AttributeError) as exc:
        refused.append(f"SCHED_FIFO {priority}: {exc}")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            log.info("pinned to CPU %d", cpu)
        except (OSError, ValueError, AttributeError) as exc:
            refused.append(f"CPU affinity {cpu}: {exc}")
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            refused.append(f"mlockall: {os.strerror(ctypes.get_errno())}")
        else:
            log.info("memory locked")
    except (OSError, AttributeError) as exc:
        refused.append(f"mlockall: {exc}")
    for item in refused:
        log.warning("real-time option not applied, running on without it: %s", item)
    return refused


def freeze_gc() -> None:
    """Move everything allocated at start-up out of the collector's sight (gc.freeze)."""
    gc.collect()
    gc.freeze()
