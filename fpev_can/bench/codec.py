"""Codec benchmark: one cycle's frames through our E2E codec against cantools."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from fpev_can.bench.stats import frozen_gc
from fpev_can.bench.stream import Stream
from fpev_can.vehicles.protocol import Protocol

Variant = tuple[str, Callable[[list], None], list]


def bench_codec(
    stream: Stream,
    proto: Protocol,
    *,
    repeat: int = 5,
    block: int = 500,
    max_cycles: int | None = None,
) -> dict[str, Any]:
    """Per cycle: decode four wheel frames and ACCEL, encode TORQUE_CMD; ours vs cantools.
    And the output check of the cycle's torque frame (:mod:`fpev_can.canbus.tx_check`)
    against the same rule on cantools' decoding of it.

    The stream is cut into blocks of ``block`` cycles; the variants run block by block,
    interleaved, ``repeat`` times. Per variant the figure is the median over blocks of the
    block's best time, so a preemption by another process spoils one sample of one block,
    not the figure.
    """
    n = len(stream.cycles[:max_cycles] if max_cycles else stream.cycles)
    res = _time_variants(
        [*_codec_variants(stream, proto, n), *_output_check_variants(stream, proto, n)],
        n,
        block,
        repeat,
    )
    return {
        "codec_us_per_cycle": round(res["ours"], 3),
        "cantools_us_per_cycle": round(res["cantools"], 3),
        "codec_speedup_vs_cantools": round(res["cantools"] / res["ours"], 2),
        "cantools_e2e_us_per_cycle": round(res["cantools_e2e"], 3),
        "codec_speedup_vs_cantools_e2e": round(res["cantools_e2e"] / res["ours"], 2),
        "output_check_us_per_cycle": round(res["output_check"], 3),
        "output_check_cantools_us_per_cycle": round(res["output_check_cantools"], 3),
        "output_check_speedup_vs_cantools": round(
            res["output_check_cantools"] / res["output_check"], 2
        ),
        "codec_cycles": n,
        "codec_block_cycles": block,
        "codec_repeat": repeat,
    }


def _time_variants(variants: list[Variant], n: int, block: int, repeat: int) -> dict[str, float]:
    """Per variant: the median over blocks of each block's best time, us per cycle."""
    starts = list(range(0, n, block))
    best = {name: [float("inf")] * len(starts) for name, _, _ in variants}
    clock = time.perf_counter_ns
    frozen_gc()
    for _ in range(max(1, repeat)):
        for b, s0 in enumerate(starts):
            for name, fn, data in variants:
                chunk = data[s0 : s0 + block]
                t0 = clock()
                fn(chunk)
                best[name][b] = min(best[name][b], (clock() - t0) / 1e3 / len(chunk))
    return {name: float(np.median(v)) for name, v in best.items()}


def _codec_variants(stream: Stream, proto: Protocol, n: int) -> list[Variant]:
    """Our codec, cantools, and cantools plus the E2E CRC (the same job as ours)."""
    from fpev_can.canbus.e2e import e2e_crc

    db = proto.codec.db
    by_id = proto.codec.by_id
    tq = proto.torque_message
    tid = tq.frame_id
    ours_in, theirs_in = _codec_inputs(stream, proto, n)

    def ours(cycles_in: list) -> None:
        for sensors, payload, counter in cycles_in:
            for cid, data in sensors:
                if by_id[cid].decode_e2e(data) is None:
                    raise AssertionError("CRC")
            tq.encode_e2e(payload, counter)

    decode_message, encode_message = db.decode_message, db.encode_message

    def cantools_plain(cycles_in: list) -> None:
        for sensors, values in cycles_in:
            for cid, data in sensors:
                decode_message(cid, data, decode_choices=False)
            encode_message(tid, values)

    def cantools_e2e(cycles_in: list) -> None:  # the same job as ours: CRC checked and filled
        for sensors, values in cycles_in:
            for cid, data in sensors:
                decode_message(cid, data, decode_choices=False)
                if data[0] != e2e_crc(cid, data[1:]):
                    raise AssertionError("CRC")
            data = bytearray(encode_message(tid, values))
            data[0] = e2e_crc(tid, bytes(data[1:]))

    return [
        ("ours", ours, ours_in),
        ("cantools", cantools_plain, theirs_in),
        ("cantools_e2e", cantools_e2e, theirs_in),
    ]


def _output_check_variants(stream: Stream, proto: Protocol, n: int) -> list[Variant]:
    """The output check of each cycle's torque frame, and the same rule on cantools'."""
    from fpev_can.canbus.tx_check import torque_window

    tq = proto.torque_message
    check = proto.output_check.check
    decode_message = proto.codec.db.decode_message
    frames_in = [[(tq.frame_id, data)] for data in stream.torque[:n]]
    # the request each cycle ran with (the recorded input's driver torque, 0 when lost)
    requests = [rec[6] if rec[9] else 0.0 for rec in stream.inputs[:n]]
    request = min(r for r in requests if r > 0.0)  # the cap every frame is checked under
    if any(check(frames, request, False) for frames in frames_in):
        raise AssertionError("the stream's torque frames fail the output check")
    wheel_signals = [
        (w.torque.signal, w.torque.factor)
        for w in proto.wheels
        if w.torque is not None and w.torque.mc is tq
    ]
    lo, hi = torque_window(request, proto.cfg.controller.torque_max_nm)

    def output_check(frames_list: list) -> None:
        for frames in frames_list:
            check(frames, request, False)

    def output_check_cantools(frames_list: list) -> None:  # the same rule on cantools' values
        for frames in frames_list:
            for fid, data in frames:
                values = decode_message(fid, data, decode_choices=False)
                for name, factor in wheel_signals:
                    if not lo <= values[name] * factor <= hi:
                        raise AssertionError("rule")

    return [
        ("output_check", output_check, frames_in),
        ("output_check_cantools", output_check_cantools, frames_in),
    ]


def _codec_inputs(stream: Stream, proto: Protocol, n_cycles: int) -> tuple[list, list]:
    """Per cycle of the first ``n_cycles``: the sensor frames and the torque frame's
    content, as our codec takes it (payload values, counter) and as cantools does (a
    signal dict)."""
    db = proto.codec.db
    sensor_ids = set(proto.sensor_ids)
    tq = proto.torque_message
    tid = tq.frame_id
    i_ctr = tq.signal_index("COUNTER")
    ours_in, theirs_in = [], []
    for k, group in enumerate(stream.cycles[:n_cycles]):
        sensors = [(cid, data) for cid, data in group if cid in sensor_ids]
        dec = tq.decode(stream.torque[k])
        payload = [dec[tq.signal_index(n)] for n in tq.payload_names]
        ours_in.append((sensors, payload, dec[i_ctr]))
        theirs_in.append((sensors, db.decode_message(tid, stream.torque[k], decode_choices=False)))
    return ours_in, theirs_in
