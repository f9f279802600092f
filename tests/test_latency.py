"""Issue 12 item 8: the controller's latency record has a fixed size however long it runs."""

import numpy as np
import pytest

from fpev_can.nodes.latency import LatencyHistogram


def test_percentiles_within_two_percent_and_max_exact():
    rng = np.random.default_rng(1)
    values = rng.lognormal(mean=4.0, sigma=0.6, size=20_000)  # ~55 us, a long tail
    h = LatencyHistogram()
    for v in values:
        h.add(float(v))
    for q in (50, 99, 99.9):
        assert h.percentile(q) == pytest.approx(np.percentile(values, q), rel=0.021)
    assert h.max == values.max() and len(h) == len(values)
    s = h.summary()
    assert set(s) == {"p50", "p99", "p999", "max"}


def test_memory_is_constant():
    h = LatencyHistogram()
    size = h.counts.nbytes
    for k in range(200_000):
        h.add(10.0 + (k % 1000))
    h.add(0.0)  # below the range: the first bin
    h.add(1e12)  # above it: the last
    assert h.counts.nbytes == size < 16_000 and h.counts.sum() == 200_002


def test_controller_node_keeps_no_per_cycle_list_unless_asked(sawyer_cfg):
    import can

    from fpev_can.nodes.controller import ControllerNode
    from fpev_can.nodes.setup import Setup, load_protocol
    from fpev_can.nodes.station import ControllerStation

    bus = can.Bus(interface="virtual", channel="latency-hist")
    try:
        st = ControllerStation(Setup(load_protocol(sawyer_cfg)))
        node = ControllerNode(st, bus, lockstep=False)
        assert node.cycle_latencies is None and isinstance(node.latency, LatencyHistogram)
        node.run(duration_s=0.05)  # timer cycles with no sensors
        assert len(node.latency) > 0 and node.cycle_latencies is None
        assert node.summary().latency_us["max"] >= node.summary().latency_us["p50"] > 0
    finally:
        bus.shutdown()
