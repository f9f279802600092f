"""The node's cycle clock on simulated time: a set runs at its own deadline (0.8 ms after
its first frame), not at the timer of the cycles before it.

After a gap in the bursts the node runs timer cycles at the period; when a burst then
begins just before the timer is due, the burst is the pending set's and the timer must
not cut it short (on the two-process bench it did, 32-107 times a minute: a deadline
cycle on the burst's first frames, the rest a late rest or the beginning of a phase out
of step). The clocks are simulated, so no test here depends on the machine's timing.
"""

from __future__ import annotations

import collections

import can

import fpev_can.nodes.controller as controller
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.nodes.vehicle import VehicleStation
from simulated_time import SimulatedTime

K0 = 60  # the burst after the gap
GAP_S = 0.0036  # the sender held before burst K0: the timer due 0.24 ms into it
SPREAD_S = 10e-6  # between two frames of a burst


class _BurstBus:
    """The simulated car's bursts on simulated time, frames ``SPREAD_S`` apart; before
    burst ``K0`` the sender is held ``GAP_S``, and that burst's required frames after the
    first two come ``rest_delay_s`` after them."""

    def __init__(self, clock: SimulatedTime, vehicle: VehicleStation, rest_delay_s: float):
        self.clock, self.vehicle = clock, vehicle
        required = set(vehicle.proto.sensor_ids)
        self.queue: collections.deque = collections.deque()
        t = clock.t + 0.001
        for k in range(K0 + 40):
            if k == K0:
                t += GAP_S
                self.k0_at = t  #: when burst K0's first frame arrives
            frames = vehicle.sensor_frames()
            vehicle.advance()
            seen = 0
            for i, (can_id, data) in enumerate(frames):
                arrival = t + i * SPREAD_S
                if can_id in required:
                    seen += 1
                    if k == K0 and seen > 2:
                        arrival += rest_delay_s
                self.queue.append((arrival, can_id, data))
            t += vehicle.ts

    def recv(self, timeout=None):
        clock = self.clock
        until = clock.t + (timeout or 0.0)
        if self.queue and self.queue[0][0] <= until:
            arrival, can_id, data = self.queue.popleft()
            clock.t = max(clock.t, arrival) + 1e-6
            return can.Message(
                timestamp=clock.EPOCH + arrival,
                arbitration_id=can_id,
                data=data,
                is_extended_id=False,
            )
        clock.t = until
        return None

    def send(self, msg, timeout=None) -> None:
        pass


def _run(sawyer_cfg, monkeypatch, rest_delay_s: float):
    """The cycles that ran in the gap before burst K0 (the timer's: no set), the first
    that ran after K0's first frame came, and when it came; a cycle is (when it ran, on
    simulated time; the frames of its set; whether it was a deadline cycle)."""
    clock = SimulatedTime()
    monkeypatch.setattr(controller, "time", clock)
    proto = load_protocol(sawyer_cfg)
    bus = _BurstBus(clock, VehicleStation(Setup(proto)), rest_delay_s)
    cycles: list[tuple[float, int, bool]] = []
    last = [0]

    def on_cycle(st: ControllerStation) -> None:
        late = st.stats.deadline_cycles != last[0]
        last[0] = st.stats.deadline_cycles
        cycles.append((clock.t, st.ran_set_size, late))

    node = controller.ControllerNode(
        ControllerStation(Setup(proto)), bus, lockstep=False, on_cycle=on_cycle
    )
    node.run(duration_s=(K0 + 40) * 0.001 + GAP_S + 0.005)
    monkeypatch.undo()
    k = next(i for i, c in enumerate(cycles) if c[0] > bus.k0_at)
    last_set = max(i for i in range(k) if cycles[i][1])
    return cycles[last_set + 1 : k], cycles[k], bus.k0_at


def test_a_burst_after_a_gap_runs_at_its_own_deadline(sawyer_cfg, monkeypatch):
    """The burst's rest comes 0.5 ms after its first two frames, within the set's
    deadline (0.8 ms after its first frame): the cycle runs on the whole burst, no
    deadline cycle, though the timer (a period after the last timer cycle) was due in
    between. Timer cycles ran in the gap."""
    deadline = sawyer_cfg.service.deadline_s
    assert deadline > 0.5e-3 + 2 * SPREAD_S
    gap, after, k0_at = _run(sawyer_cfg, monkeypatch, rest_delay_s=0.5e-3)
    assert len(gap) >= 2 and all(size == 0 and late for _, size, late in gap)  # the timer's
    ts = sawyer_cfg.estimator.sample_time_s
    assert k0_at < gap[-1][0] + ts < k0_at + 0.5e-3  # the timer was due before the rest came
    t, size, late = after
    assert size == 5 and not late, after
    assert 0.5e-3 < t - k0_at < deadline


def test_a_burst_whose_rest_is_later_than_the_deadline_runs_on_it(sawyer_cfg, monkeypatch):
    """The rest 1.2 ms after the first two frames, past the set's deadline: the set's own
    deadline runs the cycle on those two (a deadline cycle), about 0.8 ms after them."""
    deadline = sawyer_cfg.service.deadline_s
    _, after, k0_at = _run(sawyer_cfg, monkeypatch, rest_delay_s=1.2e-3)
    t, size, late = after
    assert size == 2 and late, after
    assert deadline <= t - k0_at < deadline + 0.1e-3
