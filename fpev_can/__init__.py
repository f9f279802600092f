"""fpev-can: slip ratio estimation and control for in-wheel-motor EVs over CAN."""

from fpev_can import compiled as _compiled

__version__ = "0.1.0"

# before any per-cycle module is imported: compiled, or (stale or pure) from source
_compiled.install()
