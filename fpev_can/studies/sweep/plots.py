"""Sweep figures (PNG, matplotlib Agg) and the best-cutoff table.

Written when the swept keys allow them:

``error_vs_cutoff.png``  the study's two error metrics against ``estimator.cutoff_hz`` (log x),
                         one line per ``encoders.load_bits``: the noise / phase-delay trade-off
                         of section III-B, the best cutoff of each line marked.
``best_cutoff.png`` and  per resolution, the cutoff that minimises the spec's objective and
``best_cutoff.csv``      that minimum; the paper's cutoffs and the fc ~ 2^(n/2) rule for
                         reference.
``map.png``              the objective over (cutoff, resolution), log colour scale.
``slip_by_road.png``     per ``scenario.road`` value: settled slip against the target for the
                         control study, the objective otherwise; one series per the first
                         other swept key.

Keys a figure does not show (seeds, noise, ...) are averaged over: each value plotted is the
mean of the metric over the points that share the figure's keys.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib.colors import LogNorm

from fpev_can.estimation.differentiator import CUTOFF_HZ
from fpev_can.report.png import plt, save_png
from fpev_can.studies import paper
from fpev_can.studies.sweep.catalog import STUDIES
from fpev_can.studies.sweep.spec import SweepSpec

CUTOFF = "estimator.cutoff_hz"
BITS = "encoders.load_bits"
ROAD = "scenario.road"
UNITS = {
    "omega_err_max": "rad/s",
    "omega_err_rms": "rad/s",
    "omega_dot_err_max": "rad/s²",
    "omega_dot_err_rms": "rad/s²",
}


def _label(metric: str) -> str:
    unit = UNITS.get(metric)
    return f"{metric} [{unit}]" if unit else metric


def mean_by(rows: list[dict], keys: list[str], metric: str) -> dict[tuple, float]:
    """Mean of ``metric`` over the rows sharing the values of ``keys`` (NaNs ignored)."""
    acc: dict[tuple, list[float]] = defaultdict(list)
    for r in rows:
        v = r.get(metric)
        if v is not None and not (isinstance(v, float) and math.isnan(v)):
            acc[tuple(r[k] for k in keys)].append(float(v))
    return {k: float(np.mean(v)) for k, v in acc.items() if v}


def best_per(
    rows: list[dict], metric: str, x: str = CUTOFF, series: str | None = BITS
) -> list[dict]:
    """Per value of ``series``: the ``x`` that minimises the mean ``metric``.

    ``at_edge`` tells that the minimum lies on the first or last grid value, i.e. the grid
    does not bracket the optimum.
    """
    keys = [series, x] if series else [x]
    means = mean_by(rows, keys, metric)
    groups: dict = defaultdict(list)
    for k, v in means.items():
        groups[k[0] if series else None].append((k[-1], v))
    out = []
    for s in sorted(groups, key=lambda v: (v is None, v)):
        pts = sorted(groups[s])
        i = int(np.argmin([v for _, v in pts]))
        out.append(
            {
                "series": s,
                "best_x": pts[i][0],
                "best_value": pts[i][1],
                "n_x": len(pts),
                "at_edge": len(pts) > 1 and i in (0, len(pts) - 1),
            }
        )
    return out


def _colors(values: list) -> dict:
    cmap = plt.get_cmap("viridis")
    n = max(1, len(values) - 1)
    return {v: cmap(i / n) for i, v in enumerate(values)}


def plot_error_vs_cutoff(spec: SweepSpec, rows: list[dict], path: Path) -> Path:
    st = STUDIES[spec.study["name"]]
    series = BITS if BITS in spec.keys else None
    metrics = list(dict.fromkeys(st.plot_metrics))
    fig, axes = plt.subplots(1, len(metrics), figsize=(6 * len(metrics), 4.5), squeeze=False)
    svals = sorted({r[series] for r in rows}) if series else [None]
    colors = _colors(svals)
    for ax, metric in zip(axes[0], metrics, strict=True):
        means = mean_by(rows, [series, CUTOFF] if series else [CUTOFF], metric)
        positive = all(v > 0 for v in means.values())
        for s in svals:
            pts = sorted((k[-1], v) for k, v in means.items() if not series or k[0] == s)
            if not pts:
                continue
            xs, ys = zip(*pts, strict=True)
            lbl = f"{s} bit" if series else None
            ax.plot(xs, ys, "-", marker=".", ms=3, color=colors[s], label=lbl, lw=1.2)
            i = int(np.argmin(ys))
            ax.plot(xs[i], ys[i], "o", mfc="none", color=colors[s], ms=7)
        ax.set_xscale("log")
        if positive:
            ax.set_yscale("log")
        ax.set(xlabel="pseudo-differentiator cutoff fc [Hz]", ylabel=_label(metric), title=metric)
        ax.grid(True, which="both", alpha=0.3)
    if series:
        axes[0][-1].legend(fontsize=7, ncol=2 if len(svals) > 8 else 1, loc="best")
    fig.suptitle(f"{spec.name}: error against cutoff per resolution (○ best)", fontsize=10)
    return save_png(fig, path)


def plot_best_cutoff(spec: SweepSpec, best: list[dict], path: Path) -> Path:
    bits = [b["series"] for b in best]
    fc = [b["best_x"] for b in best]
    err = [b["best_value"] for b in best]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.semilogy(bits, fc, "o-", color="tab:blue", label="best cutoff (this sweep)")
    edge = [(b["series"], b["best_x"]) for b in best if b["at_edge"]]
    if edge:
        ax.semilogy(*zip(*edge, strict=True), "x", color="k", ms=9, label="at the grid's edge")
    ref = np.array(sorted(bits), dtype=float)
    if len(ref):
        ax.semilogy(
            ref,
            240.0 * 2.0 ** ((ref - 20.0) / 2.0),
            ":",
            color="tab:gray",
            label="fc ∝ 2^(n/2) through 20 bit, 240 Hz",
        )
    pb = [b for b in sorted(CUTOFF_HZ) if min(bits) <= b <= max(bits)]
    if pb:
        ax.semilogy(
            pb,
            [CUTOFF_HZ[b] for b in pb],
            "s",
            mfc="none",
            color="tab:red",
            ms=9,
            label="the paper's Fig. 9-11 cutoffs",
        )
    ax.set(
        xlabel="encoder resolution [bit]",
        ylabel="best cutoff fc [Hz]",
        title=f"{spec.name}: cutoff minimising {spec.objective}",
    )
    ax.grid(True, which="both", alpha=0.3)
    ax2 = ax.twinx()
    ax2.semilogy(bits, err, "d--", color="tab:green", ms=4, lw=1, label=f"{spec.objective} at best")
    ax2.set_ylabel(_label(spec.objective), color="tab:green")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
    return save_png(fig, path)


def plot_map(spec: SweepSpec, rows: list[dict], best: list[dict], path: Path) -> Path:
    means = mean_by(rows, [BITS, CUTOFF], spec.objective)
    bits = sorted({k[0] for k in means})
    cut = sorted({k[1] for k in means})
    z = np.full((len(bits), len(cut)), np.nan)
    for (b, c), v in means.items():
        z[bits.index(b), cut.index(c)] = v
    fig, ax = plt.subplots(figsize=(8, 5))
    pos = z[np.isfinite(z) & (z > 0)]
    norm = LogNorm(pos.min(), pos.max()) if pos.size else None
    xe = _edges(np.array(cut, dtype=float), log=True)
    ye = _edges(np.array(bits, dtype=float), log=False)
    mesh = ax.pcolormesh(xe, ye, z, norm=norm, cmap="magma_r", shading="flat")
    fig.colorbar(mesh, ax=ax, label=_label(spec.objective))
    ax.plot(
        [b["best_x"] for b in best],
        [b["series"] for b in best],
        "o-",
        color="cyan",
        ms=4,
        lw=1,
        label="best cutoff per resolution",
    )
    edge = [b for b in best if b["at_edge"]]
    if edge:
        ax.plot(
            [b["best_x"] for b in edge],
            [b["series"] for b in edge],
            "x",
            color="k",
            ms=7,
            label="best at the grid's edge",
        )
    pb = [b for b in sorted(CUTOFF_HZ) if bits[0] <= b <= bits[-1]]
    if pb:
        ax.plot(
            [CUTOFF_HZ[b] for b in pb],
            pb,
            "s",
            mfc="none",
            mec="tab:blue",
            ms=8,
            label="the paper's Fig. 9-11 cutoffs",
        )
    if spec.study["name"] == "differentiation":
        ax.axvline(
            1.0 / (2.0 * math.pi * paper.FIG4_TAU_S),
            color="tab:blue",
            ls=":",
            lw=1,
            label="the paper's Fig. 4: τd = 1/40π (20 Hz)",
        )
    ax.set_xscale("log")
    ax.set(
        xlabel="pseudo-differentiator cutoff fc [Hz]",
        ylabel="encoder resolution [bit]",
        title=f"{spec.name}: {spec.objective}",
    )
    ax.legend(fontsize=8, loc="lower right")
    return save_png(fig, path)


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    if len(v) == 1:
        return np.array([v[0] / 1.2, v[0] * 1.2]) if log else np.array([v[0] - 0.5, v[0] + 0.5])
    w = np.log(v) if log else v
    mid = (w[1:] + w[:-1]) / 2
    e = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
    return np.exp(e) if log else e


def plot_roads(spec: SweepSpec, rows: list[dict], path: Path) -> Path:
    roads = list(dict.fromkeys(r[ROAD] for r in rows))
    others = [
        k
        for k in spec.keys
        if k != ROAD and k != "simulation.seed" and len({r[k] for r in rows}) > 1
    ]
    series = others[0] if others else None
    svals = sorted({r[series] for r in rows}) if series else [None]
    colors = _colors(svals)
    control = spec.study["name"] == "control"
    fig, ax = plt.subplots(figsize=(max(6, 1.4 * len(roads) + 3), 4.5))
    width = 0.7 / max(1, len(svals))
    keys = [ROAD, series] if series else [ROAD]
    if control:
        mean = mean_by(rows, keys, "lambda_mean_settled")
        pp = mean_by(rows, keys, "lambda_pp_settled")
        peak = mean_by(rows, keys, "lambda_peak")
    else:
        mean = mean_by(rows, keys, spec.objective)
    for j, s in enumerate(svals):
        xs, ys, es, pk = [], [], [], []
        for i, road in enumerate(roads):
            k = (road, s) if series else (road,)
            if k not in mean:
                continue
            xs.append(i + (j - (len(svals) - 1) / 2) * width)
            ys.append(mean[k])
            if control:
                es.append(pp[k] / 2)
                pk.append(peak[k])
        lbl = f"{series.split('.')[-1]} = {s}" if series else None
        if control:
            ax.errorbar(xs, ys, yerr=es, fmt="o", color=colors[s], capsize=3, label=lbl)
            ax.plot(xs, pk, "v", color=colors[s], mfc="none", ms=6)
        else:
            ax.bar(xs, ys, width=width * 0.9, color=colors[s], label=lbl)
    if control:
        targets = sorted({r["lambda_target"] for r in rows})
        for t in targets:
            ax.axhline(t, color="k", ls="--", lw=1, label=f"target λ* = {t:g}")
        lo = spec.study["settled_s"][0]
        ax.set_ylabel("slip ratio λ: settled mean ± pp/2, ▽ peak")
        title = f"slip tracking across roads (settled from {lo:g} s)"
    else:
        ax.set_ylabel(spec.objective)
        title = f"{spec.objective} across roads"
    ax.set_xticks(range(len(roads)))
    ax.set_xticklabels([str(r) for r in roads], rotation=20 if len(roads) > 5 else 0, fontsize=8)
    ax.set_title(f"{spec.name}: {title}")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return save_png(fig, path)


def write_best(best: list[dict], spec: SweepSpec, path: Path) -> Path:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow([BITS, "best_" + CUTOFF, spec.objective, "cutoffs_tried", "at_grid_edge"])
        for b in best:
            w.writerow(
                [
                    b["series"],
                    repr(float(b["best_x"])),
                    repr(b["best_value"]),
                    b["n_x"],
                    b["at_edge"],
                ]
            )
    return path


def write_plots(spec: SweepSpec, rows: list[dict], out: Path) -> list[Path]:
    """All figures the swept keys allow, into ``out``; returns the files written."""
    out = Path(out)
    files: list[Path] = []
    if CUTOFF in spec.keys:
        files.append(plot_error_vs_cutoff(spec, rows, out / "error_vs_cutoff.png"))
        if BITS in spec.keys:
            best = best_per(rows, spec.objective)
            files.append(write_best(best, spec, out / "best_cutoff.csv"))
            files.append(plot_best_cutoff(spec, best, out / "best_cutoff.png"))
            files.append(plot_map(spec, rows, best, out / "map.png"))
    if ROAD in spec.keys:
        files.append(plot_roads(spec, rows, out / "slip_by_road.png"))
    return files
