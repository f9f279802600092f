"""The report table of a benchmark result: (figure, target, measured, baseline, ratio, met)."""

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


def info_row(figure: str, measured: str, baseline: str = "-") -> Row:
    """A row with no target and no ratio: a figure shown beside its baseline."""
    return (figure, "-", measured, baseline, "-", "-")


def table_rows(r: dict) -> list[Row]:
    """(figure, target, measured, baseline, ratio, met) rows for the report."""
    rows: list[Row] = []
    if "codec_us_per_cycle" in r:
        rows += _codec_rows(r)
    if "cycle_compute_us" in r:
        rows += _cycle_rows(r) + _adaptive_target_rows(r)
    if r.get("closed_loop"):
        rows += _loop_rows(r) + _loop_machine_rows(r) + _loop_miss_rows(r)
    if r.get("closed_loop_two_process"):
        rows += two_process_rows(r)
    if "replay_frames_per_s" in r:
        rows += _replay_rows(r)
    return rows


def _codec_rows(r: dict) -> list[Row]:
    f = cell
    rows = []
    rows.append(
        (
            "codec, us per cycle (5 decode_e2e + 1 encode_e2e)",
            ">= 8x faster",
            f(r.get("codec_us_per_cycle"), "{:.2f}"),
            f(r.get("cantools_us_per_cycle"), "{:.2f}") + " (cantools, no CRC)",
            f(r.get("codec_speedup_vs_cantools"), "{:.1f}x"),
            met_cell(r, "codec_speedup_vs_cantools"),
        )
    )
    rows.append(
        (
            "codec vs cantools + CRC, us per cycle",
            "-",
            f(r.get("codec_us_per_cycle"), "{:.2f}"),
            f(r.get("cantools_e2e_us_per_cycle"), "{:.2f}") + " (cantools + e2e_crc)",
            f(r.get("codec_speedup_vs_cantools_e2e"), "{:.1f}x"),
            "-",
        )
    )
    if "output_check_us_per_cycle" in r:
        rows.append(
            (
                "output check of TORQUE_CMD, us per cycle",
                "-",
                f(r.get("output_check_us_per_cycle"), "{:.2f}"),
                f(r.get("output_check_cantools_us_per_cycle"), "{:.2f}") + " (rule on cantools)",
                f(r.get("output_check_speedup_vs_cantools"), "{:.1f}x"),
                "-",
            )
        )
    return rows


def _cycle_rows(r: dict) -> list[Row]:
    f = cell
    rows: list[Row] = []
    cc, cs, cb = (
        r.get(k, {}) for k in ("cycle_compute_us", "cycle_station_us", "cycle_cantools_us")
    )
    for q, tgt, key in (
        ("p50", "<= 50", "cycle_compute_us.p50"),
        ("p99", "-", None),
        ("p999", "<= 250", "cycle_compute_us.p999"),
        ("max", "-", None),
    ):
        rows.append(
            (
                f"core.step, 4 wheels, us {q}",
                tgt,
                f(cc.get(q)),
                f(cb.get(q)) + " (cantools + step)",
                f(cb[q] / cc[q] if cc.get(q) and cb.get(q) else None, "{:.1f}x"),
                met_cell(r, key) if key else "-",
            )
        )
    for q in ("p50", "p99", "p999", "max"):
        rows.append(
            (
                f"station cycle (on_frame x frames, encode), us {q}",
                "-",
                f(cs.get(q)),
                f(cb.get(q)) + " (cantools + step)",
                f(cb[q] / cs[q] if cs.get(q) and cb.get(q) else None, "{:.1f}x"),
                "-",
            )
        )

    def quad(d: dict) -> str:
        return " / ".join(f(d.get(q)) for q in ("p50", "p99", "p999", "max")) if d else "-"

    bcpu = r.get("cycle_cantools_cpu_us", {})
    for name, key in (("core.step", "cycle_compute"), ("station cycle", "cycle_station")):
        rows.append(
            info_row(
                f"{name}, thread CPU time, us p50 / p99 / p999 / max",
                quad(r.get(f"{key}_cpu_us", {})),
                quad(bcpu) + " (cantools + step)",
            )
        )
    rows.append(
        info_row(
            "cycle samples preempted (wall - CPU > 20 us): core / station",
            f"{cc.get('preempted', '-')} / {cs.get('preempted', '-')} of {cc.get('n', '-')}",
            f"{cb.get('preempted', '-')} of {cb.get('n', '-')}",
        )
    )
    return rows


def _adaptive_target_rows(r: dict) -> list[Row]:
    """core.step with the adaptive slip target beside the fixed target's, same run."""
    f = cell
    rows: list[Row] = []
    ca, cf, at = (
        r.get(k, {})
        for k in ("cycle_adaptive_target_us", "cycle_fixed_target_us", "adaptive_target")
    )
    if at:
        rows.append(
            (
                f"core.step, adaptive slip target, {at['wheels']} wheels, us p50",
                "<= 50",
                f(ca.get("p50")),
                f(cf.get("p50")) + " (fixed target)",
                f(at.get("ratio_p50"), "{:.2f}x"),
                met_cell(r, "cycle_adaptive_target_us.p50"),
            )
        )
        rows.append(
            (
                "adaptive slip target, us per wheel and cycle (mean thread CPU)",
                "<= 5",
                f(at.get("us_per_wheel"), "{:.2f}"),
                "core.step, fixed target",
                f(at.get("ratio_mean_cpu"), "{:.2f}x"),
                met_cell(r, "adaptive_target.us_per_wheel"),
            )
        )

    return rows


def _loop_rows(r: dict) -> list[Row]:
    """Deadline misses, latencies and jitter of the closed loop beside its baseline."""
    f = cell
    rows: list[Row] = []
    cl, cb2 = r["closed_loop"], r.get("closed_loop_baseline")
    b = cb2 or {}
    si = f"switch interval {b.get('switch_interval_s', 0.005):g} s, {b.get('duration_s', 0):.3g} s"
    fifo = str(cl.get("scheduling", {}).get("controller", "")).startswith("SCHED_FIFO")
    rows.append(
        (
            (
                f"closed loop {cl['duration_s']:.3g} s, switch interval "
                f"{cl['switch_interval_s']:g} s{', SCHED_FIFO' if fifo else ''}: "
                f"deadline misses (of {cl['cycles']:,} cycles)"
            ),
            "0",
            f"{cl['deadline_misses']}",
            f"{b.get('deadline_misses', '-')} (of {b.get('cycles', 0):,}; {si})",
            "-",
            met_cell(r, "closed_loop.deadline_misses"),
        )
    )
    for q in ("p50", "p99", "p999", "max"):
        rows.append(
            info_row(
                f"closed loop: node latency, us {q}",
                f(cl["latency_us"][q]),
                f(b.get("latency_us", {}).get(q)),
            )
        )
    for q in ("p50", "p99", "max"):
        rows.append(
            info_row(
                f"closed loop: sensor burst -> TORQUE_CMD, us {q}",
                f(cl["sensor_to_torque_us"][q]),
                f(b.get("sensor_to_torque_us", {}).get(q)),
            )
        )
    j, bj = cl["torque_period_jitter_us"], b.get("torque_period_jitter_us", {})
    rows.append(
        info_row(
            "closed loop: TORQUE_CMD period jitter, us std / p99 / max",
            f"{j['std']:.1f} / {j['p99_abs']:.1f} / {j['max_abs']:.1f}",
            (f"{bj['std']:.1f} / {bj['p99_abs']:.1f} / {bj['max_abs']:.1f}" if bj else "-"),
        )
    )
    vj, vbj = cl["vehicle_burst_period_jitter_us"], b.get("vehicle_burst_period_jitter_us")
    rows.append(
        info_row(
            "closed loop: vehicle sensor-burst period jitter, us std / p99 / max",
            f"{vj['std']:.1f} / {vj['p99_abs']:.1f} / {vj['max_abs']:.1f}",
            (f"{vbj['std']:.1f} / {vbj['p99_abs']:.1f} / {vbj['max_abs']:.1f}" if vbj else "-"),
        )
    )
    rows.append(
        info_row(
            "closed loop: vehicle overruns / max lag us (warm-up included)",
            f"{cl['vehicle_overruns']} / {cl['vehicle_max_lag_us']:,.0f}",
            (f"{b['vehicle_overruns']} / {b['vehicle_max_lag_us']:,.0f}" if b else "-"),
        )
    )
    return rows


def _loop_machine_rows(r: dict) -> list[Row]:
    """The machine's load during the loop, and the misses when it was quiet or loaded."""
    rows: list[Row] = []
    cl, cb2 = r["closed_loop"], r.get("closed_loop_baseline")

    def mach(d: dict) -> str:
        m = d.get("machine", {}) if d else {}
        cs_ = d.get("context_switches", {}) if d else {}
        if not m:
            return "-"
        return (
            f"{m.get('others_cpus', '-')} others, {m.get('steal_cpus', '-')} steal, "
            f"{m.get('own_cpus', '-')} own; invol. switches ctrl "
            f"{cs_.get('controller', {}).get('involuntary', '-')}, veh "
            f"{cs_.get('vehicle', {}).get('involuntary', '-')}"
        )

    rows.append(
        info_row(
            "closed loop: CPUs taken by others (incl. steal) / steal / this process",
            mach(cl),
            mach(cb2 or {}),
        )
    )

    def split(d: dict) -> str:
        m = (d or {}).get("misses_by_machine_load")
        if not m:
            return "-"
        return (
            f"{m['quiet_misses']} in {m['quiet_s']:g} s quiet, "
            f"{m['loaded_misses']} in {m['loaded_s']:g} s loaded"
        )

    rows.append(
        info_row(
            "closed loop: misses when others + steal < 0.25 CPU (quiet) / more",
            split(cl),
            split(cb2 or {}),
        )
    )
    return rows


def _loop_miss_rows(r: dict) -> list[Row]:
    """What the loop's misses had to do with: their causes, GC, frame read delays."""
    f = cell
    rows: list[Row] = []
    cl, cb2 = r["closed_loop"], r.get("closed_loop_baseline")
    b = cb2 or {}

    def causes(d: dict) -> str:
        c = (d or {}).get("miss_causes")
        if not c:
            return "-"
        return (
            f"{c['no_sensor_frame']} / {c['vehicle_stalled_mid_burst']} / "
            f"{c['controller_starved']} / {c['next_cycle_frame_first']} "
            f"({c['with_gc']} with GC)"
        )

    rows.append(
        info_row(
            (
                "closed loop: misses by cause: no frame / vehicle stalled mid-burst / "
                "controller starved / next burst first"
            ),
            causes(cl),
            causes(cb2 or {}),
        )
    )

    def gcs(d: dict) -> str:
        g = (d or {}).get("gc")
        if not g:
            return "-"
        c, m = g["collections"], g["max_pause_us"]
        return f"{c[0]}/{c[1]}/{c[2]}, max {m[0]:,.0f}/{m[1]:,.0f}/{m[2]:,.0f} us"

    rows.append(
        info_row("closed loop: GC collections gen 0/1/2, longest pause", gcs(cl), gcs(cb2 or {}))
    )
    for q in ("p50", "p99", "max"):
        rows.append(
            info_row(
                f"closed loop: frame sent -> read by the controller, us {q}",
                f(cl.get("miss_causes", {}).get("send_to_read_us", {}).get(q)),
                f(b.get("miss_causes", {}).get("send_to_read_us", {}).get(q)),
            )
        )
    return rows


def _replay_rows(r: dict) -> list[Row]:
    f = cell
    rows: list[Row] = []
    rows.append(
        (
            "replay, frames/s (read_log + replay_frames)",
            ">= 600,000",
            f(r.get("replay_frames_per_s"), "{:,.0f}"),
            f(r.get("replay_baseline_frames_per_s"), "{:,.0f}") + " (LogReader + cantools)",
            f(r.get("replay_speedup_vs_baseline"), "{:.1f}x"),
            met_cell(r, "replay_frames_per_s"),
        )
    )
    rows.append(
        (
            "replay_frames alone, frames/s",
            "-",
            f(r.get("replay_core_frames_per_s"), "{:,.0f}"),
            f(r.get("replay_baseline_frames_per_s"), "{:,.0f}"),
            f(
                r["replay_core_frames_per_s"] / r["replay_baseline_frames_per_s"]
                if r.get("replay_baseline_frames_per_s")
                else None,
                "{:.1f}x",
            ),
            "-",
        )
    )
    rows.append(info_row("read_log alone, frames/s", f(r.get("read_log_frames_per_s"), "{:,.0f}")))
    return rows


def format_table(r: dict, markdown: bool = False) -> str:
    """The rows of :func:`table_rows` as aligned text or, with ``markdown``, a table."""
    header = ("figure", "target", "measured", "baseline", "ratio", "met?")
    rows = table_rows(r)
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(str(x[i])) for x in [header, *rows]) for i in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    lines = [fmt.format(*header), fmt.format(*("-" * w for w in widths))]
    lines += [fmt.format(*row) for row in rows]
    return "\n".join(lines)


def two_process_rows(r: dict) -> list[Row]:
    """The two-process closed loop beside the one-process one (when it ran too)."""
    return _headline_rows(r) + _machine_rows(r)


def _headline_rows(r: dict) -> list[Row]:
    """Misses, latency, sensor-to-torque time and the misses' causes."""
    f = cell
    tp, one = r["closed_loop_two_process"], r.get("closed_loop") or {}
    head = (
        f"closed loop, two processes over {tp['transport']} {tp['duration_s']:.3g} s, "
        f"{tp['scheduling']}"
    )
    rows: list[Row] = [
        (
            f"{head}: deadline misses (of {tp['cycles']:,} cycles)",
            "0",
            f"{tp['deadline_misses']}",
            f"{one['deadline_misses']} (of {one['cycles']:,}; one process)" if one else "-",
            "-",
            met_cell(r, "closed_loop_two_process.deadline_misses"),
        )
    ]
    for q in ("p50", "p99", "p999", "max"):
        rows.append(
            (
                f"closed loop, two processes: node latency, us {q}",
                "<= 300" if q == "p99" else "-",
                f(tp["latency_us"][q]),
                f(one.get("latency_us", {}).get(q)) + (" (one process)" if one else ""),
                "-",
                met_cell(r, "closed_loop_two_process.latency_us.p99") if q == "p99" else "-",
            )
        )
    s2t, one_s2t = tp.get("sensor_to_torque_us", {}), one.get("sensor_to_torque_us", {})
    for q in ("p50", "p99", "max"):
        rows.append(
            info_row(
                f"closed loop, two processes: sensor burst -> TORQUE_CMD, us {q}",
                f(s2t.get(q)),
                f(one_s2t.get(q)) + (" (one process)" if one else ""),
            )
        )
    c, oc = tp.get("miss_causes"), one.get("miss_causes")
    if c:
        ws = tp.get("miss_causes_with_a_stall")
        rows.append(
            info_row(
                (
                    "closed loop, two processes: misses by cause: no sensor frame / vehicle "
                    "stalled mid-burst / controller late"
                ),
                f"{c['no_sensor_frame']} / {c['vehicle_stalled_mid_burst']} / "
                f"{c['controller_late']}"
                + (
                    f" ({ws['no_sensor_frame']} / {ws['vehicle_stalled_mid_burst']} / "
                    f"{ws['controller_late']} with a machine stall)"
                    if ws
                    else ""
                ),
                f"{oc['no_sensor_frame']} / {oc['vehicle_stalled_mid_burst']} / "
                f"{oc['controller_starved'] + oc['next_cycle_frame_first']} (one process)"
                if oc
                else "-",
            )
        )
    why, g = tp.get("controller_late_reasons"), tp.get("controller_gc")
    if why:
        rows.append(
            info_row(
                (
                    "closed loop, two processes: controller late with: machine stall / "
                    "stall > 0.5 ms / GC / controller busy / waiting for a CPU / "
                    "frame rejected / after a miss / set out of step / sent late / "
                    "woken late / asleep"
                ),
                " / ".join(str(n) for n in why.values())  # in LATE_REASONS order
                + f" ({tp.get('controller_late_with_a_stale_frame')} with a frame dropped stale)",
            )
        )
    sock = tp.get("miss_causes_with_the_frame_in_the_socket")
    if sock:
        rows.append(
            info_row(
                (
                    "closed loop, two processes: of those, the cycle ran with a frame it "
                    "lacked already in the controller's socket"
                ),
                (
                    f"{sock['no_sensor_frame']} / {sock['vehicle_stalled_mid_burst']} / "
                    f"{sock['controller_late']}"
                ),
            )
        )
    rp = tp.get("receive_path")
    if rp:
        wake, hop = rp["wake_up_us"], rp["stamp_to_socket_us"]
        rows.append(
            info_row(
                (
                    "closed loop, two processes: controller's receive path: wake-up in recv "
                    "(socket to read) us p50 / p99; vehicle's stamp to socket us p50 / p99; "
                    "cycles with a set out of step; complete cycles run after their deadline"
                ),
                (
                    f"{cell(wake['p50'])} / {cell(wake['p99'])}; "
                    f"{cell(hop['p50'])} / {cell(hop['p99'])}; "
                    f"{rp['cycles_out_of_step']} of {rp['cycles_with_a_set']}; "
                    f"{rp['complete_cycles_after_the_deadline']}"
                ),
            )
        )
    base = tp.get("stall_base_rate")
    if base:
        rows.append(
            info_row(
                "closed loop, two processes: share of all moments with a stall / > 0.5 ms before",
                f"{base['machine_stall']:.1%} / {base['short_machine_stall']:.1%}",
            )
        )
    if g:
        d = g.get("duration_us") or {}
        rows.append(
            info_row(
                "closed loop, two processes: controller GC: collections (gen 0/1/2), us p99 / max",
                (
                    f"{g['collections']} ({'/'.join(map(str, g['by_generation']))}), "
                    f"{cell(d.get('p99'))} / {cell(d.get('max'))}"
                ),
            )
        )
    return rows


def _machine_rows(r: dict) -> list[Row]:
    """The two-process loop's vehicle overruns, the node processes' CPU, the machine's
    load and stalls."""
    tp, one = r["closed_loop_two_process"], r.get("closed_loop") or {}
    rows: list[Row] = []
    rows.append(
        info_row(
            ("closed loop, two processes: vehicle overruns / max lag us (warm-up included)"),
            f"{tp['vehicle_overruns']} / {tp['vehicle_max_lag_us']:,.0f}",
            f"{one['vehicle_overruns']} / {one['vehicle_max_lag_us']:,.0f}" if one else "-",
        )
    )
    p = tp["processes"]
    rows.append(
        info_row(
            (
                "closed loop, two processes: CPU fraction / involuntary switches, "
                "controller; vehicle"
            ),
            (
                f"{p['controller']['cpu_fraction_of_window']} / "
                f"{p['controller']['involuntary_switches']:,}; "
                f"{p['vehicle']['cpu_fraction_of_window']} / "
                f"{p['vehicle']['involuntary_switches']:,}"
            ),
        )
    )
    m = tp.get("machine", {})
    rows.append(
        info_row(
            (
                "closed loop, two processes: CPUs taken by others (incl. steal) / steal; "
                "load average before, after"
            ),
            (
                f"{m.get('others_cpus', '-')} / {m.get('steal_cpus', '-')}; "
                f"{m.get('loadavg_before')}, {m.get('loadavg_after')}"
            ),
        )
    )
    st = tp.get("machine_stalls", {})
    per = st.get("per_cpu", {})
    rows.append(
        info_row(
            (
                f"closed loop, two processes: machine stalls (an idle probe thread woke "
                f"> {st.get('stall_threshold_us', 0):,.0f} us late), per CPU; misses with one"
            ),
            "; ".join(
                f"CPU {c}: {v['stalls']}, max {v['wake_late_us']['max']:,.0f} us"
                for c, v in per.items()
            )
            + f"; {st.get('misses_with_a_stall')} "
            f"of {tp['deadline_misses']} misses",
        )
    )
    return rows
