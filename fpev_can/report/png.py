"""matplotlib set up once for every figure the package draws: the Agg backend (no display)
and one way to save a figure as PNG. Import ``plt`` from here, not from matplotlib."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

__all__ = ["plt", "save_png"]


def save_png(fig, path: Path) -> Path:
    """Lay out ``fig``, write it to ``path`` at 110 dpi, close it; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
