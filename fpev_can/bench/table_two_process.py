"""The report table's rows of the two-process closed loop (``closed_loop_two_process``)."""

from __future__ import annotations

from fpev_can.bench.table_cells import Row, cell, met_cell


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
            (
                f"closed loop, two processes: sensor burst -> TORQUE_CMD, us {q}",
                "-",
                f(s2t.get(q)),
                f(one_s2t.get(q)) + (" (one process)" if one else ""),
                "-",
                "-",
            )
        )
    c, oc = tp.get("miss_causes"), one.get("miss_causes")
    if c:
        ws = tp.get("miss_causes_with_a_stall")
        rows.append(
            (
                (
                    "closed loop, two processes: misses by cause: no sensor frame / vehicle "
                    "stalled mid-burst / controller late"
                ),
                "-",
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
                "-",
                "-",
            )
        )
    return rows


def _machine_rows(r: dict) -> list[Row]:
    """The two-process loop's vehicle overruns, the node processes' CPU, the machine's
    load and stalls."""
    tp, one = r["closed_loop_two_process"], r.get("closed_loop") or {}
    rows: list[Row] = []
    rows.append(
        (
            ("closed loop, two processes: vehicle overruns / max lag us (warm-up included)"),
            "-",
            f"{tp['vehicle_overruns']} / {tp['vehicle_max_lag_us']:,.0f}",
            f"{one['vehicle_overruns']} / {one['vehicle_max_lag_us']:,.0f}" if one else "-",
            "-",
            "-",
        )
    )
    p = tp["processes"]
    rows.append(
        (
            (
                "closed loop, two processes: CPU fraction / involuntary switches, "
                "controller; vehicle"
            ),
            "-",
            (
                f"{p['controller']['cpu_fraction_of_window']} / "
                f"{p['controller']['involuntary_switches']:,}; "
                f"{p['vehicle']['cpu_fraction_of_window']} / "
                f"{p['vehicle']['involuntary_switches']:,}"
            ),
            "-",
            "-",
            "-",
        )
    )
    m = tp.get("machine", {})
    rows.append(
        (
            (
                "closed loop, two processes: CPUs taken by others (incl. steal) / steal; "
                "load average before, after"
            ),
            "-",
            (
                f"{m.get('others_cpus', '-')} / {m.get('steal_cpus', '-')}; "
                f"{m.get('loadavg_before')}, {m.get('loadavg_after')}"
            ),
            "-",
            "-",
            "-",
        )
    )
    st = tp.get("machine_stalls", {})
    per = st.get("per_cpu", {})
    rows.append(
        (
            (
                f"closed loop, two processes: machine stalls (an idle probe thread woke "
                f"> {st.get('stall_threshold_us', 0):,.0f} us late), per CPU; misses with one"
            ),
            "-",
            "; ".join(
                f"CPU {c}: {v['stalls']}, max {v['wake_late_us']['max']:,.0f} us"
                for c, v in per.items()
            )
            + f"; {st.get('misses_with_a_stall')} "
            f"of {tp['deadline_misses']} misses",
            "-",
            "-",
            "-",
        )
    )
    return rows
