"""The station's set rule: after a cycle on a partial set, the burst's late rest does not
start a set (so the cycles do not run a frame behind after a mid-burst stall), while a
message lost for good, a bad frame or a dropped first frame leaves sets starting as before.

The vehicle and the station run in lockstep; ``deliver`` decides, per cycle, which frames
reach the station and when, and the node's deadline is an ``on_deadline`` call when a
cycle has not run by the end of what was delivered.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can
import pytest

from fpev_can import compiled
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.nodes.vehicle import VehicleStation

Frame = tuple[int, bytes]
#: (cycle, this cycle's frames, frames held back from the cycle before) -> (frames
#: before the deadline, frames held back to the next cycle)
Deliver = Callable[[int, list[Frame], list[Frame]], tuple[list[Frame], list[Frame]]]
K0 = 50  # the stalled cycle
REPO = Path(__file__).resolve().parents[1]


def _run(
    cfg, deliver: Deliver, cycles: int = 200, vehicle: Path | None = None
) -> tuple[ControllerStation, list[str]]:
    """Run ``cycles`` cycles; each cycle's kind: "set" (ran on the burst's last frame, in
    step), "early" (ran on another frame), "deadline" (no frame ran it)."""
    p = load_protocol(cfg, vehicle=vehicle)
    st, vs = ControllerStation(Setup(p)), VehicleStation(Setup(p))
    tq_id = p.torque_message.frame_id
    kinds: list[str] = []
    held: list[Frame] = []
    for k in range(cycles):
        frames = vs.sensor_frames()
        last_required = max(i for i, (cid, _) in enumerate(frames) if cid in st.required)
        now, held = deliver(k, frames, held)
        out: list[Frame] = []
        for cid, data in now:
            cycles, late = st.stats.cycles, st.stats.deadline_cycles
            out += st.on_frame(cid, data)
            if st.stats.cycles != cycles:
                in_step = (cid, data) == frames[last_required] and st.stats.deadline_cycles == late
                kinds.append("set" if in_step else "early")
        if not any(cid == tq_id for cid, _ in out):
            out += st.on_deadline()
            kinds.append("deadline")
        for cid, data in out:
            vs.on_frame(cid, data)
    return st, kinds


def _out_of_step(kinds: list[str], after: int) -> int:
    """Cycles from ``after`` on that did not run on their own burst's last frame."""
    return sum(kind != "set" for kind in kinds[after:])


def _stall_mid_burst(cfg, vehicle: Path | None = None) -> Deliver:
    """At K0 the vehicle is held after its first two required frames; the rest of that
    burst arrives after the deadline, just before the next burst (with fewer than two
    required frames: held after the first frame)."""
    p = load_protocol(cfg, vehicle=vehicle)
    required = set(p.sensor_ids)

    def deliver(k, frames, held):
        if k != K0:
            return held + frames, []
        idx = [i for i, (cid, _) in enumerate(frames) if cid in required]
        cut = idx[min(1, len(idx) - 1)] + 1 if idx else 1
        return frames[:cut], frames[cut:]

    return deliver


def test_mid_burst_stall_leaves_no_phase_out_of_step(sawyer_cfg):
    """The remainder after the deadline cycle is the late rest, not the start of a set: one
    deadline cycle, then every cycle runs on its own burst's last frame again. Without
    the rule (sets started by the rest) every following cycle ran a frame behind."""
    st, kinds = _run(sawyer_cfg, _stall_mid_burst(sawyer_cfg))
    assert kinds[:K0] == ["set"] * K0
    assert kinds[K0] == "deadline"
    assert _out_of_step(kinds, K0 + 1) == 0, kinds[K0 : K0 + 10]
    assert st.stats.deadline_cycles == 1
    assert not st.remainder


@pytest.mark.skipif(
    compiled.active, reason="compiled: run_cycle calls _end_set natively, a patch cannot reach it"
)
def test_without_the_rule_the_phase_runs_out_of_step(sawyer_cfg, monkeypatch):
    """The test above fails without the rule: the same stall then puts every later cycle
    out of step (run early, on the next burst's frame)."""
    monkeypatch.setattr(ControllerStation, "_end_set", lambda self: self.pending.clear())
    _, kinds = _run(sawyer_cfg, _stall_mid_burst(sawyer_cfg))
    assert kinds[K0] == "deadline"
    assert _out_of_step(kinds, K0 + 1) > 100


def _drop(cfg, pick: Callable[[list[int]], int], until: int | None = None) -> Deliver:
    """From K0 (to ``until``) the required frame ``pick(required indices)`` is lost."""
    p = load_protocol(cfg)
    required = set(p.sensor_ids)

    def deliver(k, frames, held):
        if k < K0 or (until is not None and k >= until):
            return frames, []
        idx = [i for i, (cid, _) in enumerate(frames) if cid in required]
        gone = pick(idx)
        return frames[:gone] + frames[gone + 1 :], []

    return deliver


@pytest.mark.parametrize("which", ["first", "middle", "last"])
def test_a_message_lost_for_good_still_forms_sets(sawyer_cfg, which):
    """A required message gone for good: every cycle then runs on its deadline with the
    rest (as before the rule), and none is swallowed as a remainder: each cycle runs
    with its own burst's frames (the other wheels stay fresh, the lost one is lost)."""
    pick = {"first": lambda idx: idx[0], "middle": lambda idx: idx[2], "last": lambda idx: idx[-1]}
    st, kinds = _run(sawyer_cfg, _drop(sawyer_cfg, pick[which]))
    assert kinds[K0:] == ["deadline"] * (len(kinds) - K0)
    assert st.stats.cycles == len(kinds)


@pytest.mark.parametrize("which", ["first", "last"])
def test_one_dropped_frame_costs_one_deadline_cycle(sawyer_cfg, which):
    """One frame lost once: one deadline cycle, then in step again (a dropped first frame
    is not taken for a late rest: its place is before the set's)."""
    pick = {"first": lambda idx: idx[0], "last": lambda idx: idx[-1]}
    _, kinds = _run(sawyer_cfg, _drop(sawyer_cfg, pick[which], until=K0 + 1))
    assert kinds[K0] == "deadline"
    assert _out_of_step(kinds, K0 + 1) == 0


def test_bad_crc_in_the_late_rest(sawyer_cfg):
    """A late-rest frame with a bad checksum is refused (a CRC error), takes no part in
    the rule, and the next burst still forms its own set."""
    p = load_protocol(sawyer_cfg)
    base = _stall_mid_burst(sawyer_cfg)

    def deliver(k, frames, held):
        now, later = base(k, frames, held)
        if k == K0 + 1:
            cid, data = now[0]
            now = [(cid, data[:-1] + bytes([data[-1] ^ 0xFF])), *now[1:]]
        return now, later

    st, kinds = _run(sawyer_cfg, deliver)
    assert st.error_counts()["crc_errors"] >= 1
    assert kinds[K0] == "deadline"
    assert _out_of_step(kinds, K0 + 2) == 0
    assert p.sensor_ids  # (the profile has cycle-rate sensors)


def test_first_cycle_after_start_up(sawyer_cfg):
    """At start-up no place is known: a first partial set expects no remainder, so the
    first frames form sets as before."""
    p = load_protocol(sawyer_cfg)
    st = ControllerStation(Setup(p))
    vs = VehicleStation(Setup(p))
    frames = [f for f in vs.sensor_frames() if f[0] in st.required]
    st.on_frame(*frames[0])
    st.on_deadline()
    assert not st.remainder
    for f in frames[1:]:
        st.on_frame(*f)
    assert st.pending == {cid for cid, _ in frames[1:]}


def test_repeat_rule_ends_the_rest(sawyer_cfg):
    """The early (repeat) rule still runs a pending set: a new frame of an ID already
    pending runs the cycle (the rest of that burst expected), and as that frame's ID was
    in the set it is the next burst's: it starts the next set, the rule has ended."""
    p = load_protocol(sawyer_cfg)
    st = ControllerStation(Setup(p))
    vs = VehicleStation(Setup(p))

    def burst():
        return [f for f in vs.sensor_frames() if f[0] in st.required]

    for f in burst():
        st.on_frame(*f)
    second, third = burst(), burst()
    st.on_frame(*second[0])
    st.on_frame(*second[1])
    assert st.stats.deadline_cycles == 0
    st.on_frame(*third[0])  # a repeat: the partial set of two runs early
    assert st.stats.deadline_cycles == 1
    assert st.pending == {third[0][0]} and not st.remainder
    st.on_frame(*third[1])
    assert st.pending == {third[0][0], third[1][0]}


def test_late_rest_is_taken_fresh(sawyer_cfg):
    """After a deadline cycle on a partial set, the rest of that burst, arriving next, is
    taken (its values fresh for the next cycle) without starting a set."""
    p = load_protocol(sawyer_cfg)
    st = ControllerStation(Setup(p))
    vs = VehicleStation(Setup(p))
    first = [f for f in vs.sensor_frames() if f[0] in st.required]
    for f in first:
        st.on_frame(*f)
    second = [f for f in vs.sensor_frames() if f[0] in st.required]
    st.on_frame(*second[0])
    st.on_frame(*second[1])
    st.on_deadline()
    assert st.remainder == {cid for cid, _ in second[2:]}
    for f in second[2:]:
        st.on_frame(*f)
        assert not st.pending
        assert st.checks[f[0]].age == 0
    assert not st.remainder


@pytest.mark.parametrize(
    ("car", "log"),
    [
        ("rav4_2018", "rav4_2018-08-02_seg40_20-32s.log"),
        ("rav4_2019", "rav4_2019_2020-02-03_44-84s_bound.log"),
    ],
)
def test_slower_messages_form_no_sets(sawyer_cfg, car, log):
    """A real car whose wheel speeds come every 12 cycles: no message comes every cycle,
    so none is required, no frame of its real log starts a set or is taken for a late
    rest, and every cycle is one the clock runs."""
    p = load_protocol(sawyer_cfg, vehicle=REPO / "configs" / "vehicles" / f"{car}.yaml")
    st = ControllerStation(Setup(p))
    assert not st.required and p.periods
    deadlines = used = 0
    for n, msg in enumerate(can.LogReader(str(REPO / "tests" / "data" / log))):
        if msg.arbitration_id in st.checks:
            used += 1
        st.on_frame(msg.arbitration_id, bytes(msg.data))
        assert not st.pending and not st.remainder
        if n % 10 == 9:
            st.on_deadline()
            deadlines += 1
    assert used > 100
    assert st.stats.cycles == deadlines and st.stats.deadline_cycles == 0


def _stale_then_next_burst(cfg, stale: Callable[[list[int]], list[int]], cycles: int = 200):
    """At K0 the burst's required frames at the indices ``stale(required indices)`` reach
    the station dropped as stale (their sender held mid-burst, the reader woken late), and
    the next burst comes before that cycle's deadline (no ``on_deadline`` at K0). Each
    cycle's kind as in :func:`_run`."""
    p = load_protocol(cfg)
    st, vs = ControllerStation(Setup(p)), VehicleStation(Setup(p))
    tq_id = p.torque_message.frame_id
    kinds: list[str] = []
    for k in range(cycles):
        frames = vs.sensor_frames()
        idx = [i for i, (cid, _) in enumerate(frames) if cid in st.required]
        gone = {idx[i] for i in stale(list(range(len(idx))))} if k == K0 else set()
        out: list[Frame] = []
        for i, (cid, data) in enumerate(frames):
            if i in gone:
                st.drop_stale(cid)
                continue
            cycles_before, late = st.stats.cycles, st.stats.deadline_cycles
            out += st.on_frame(cid, data)
            if st.stats.cycles != cycles_before:
                in_step = i == idx[-1] and st.stats.deadline_cycles == late
                kinds.append("set" if in_step else "early")
        if k != K0 and not any(cid == tq_id for cid, _ in out):
            out += st.on_deadline()
            kinds.append("deadline")
        for cid, data in out:
            vs.on_frame(cid, data)
    return st, kinds


@pytest.mark.parametrize("first", [1, 2])
def test_stale_first_frames_keep_their_place_and_the_sets_in_step(sawyer_cfg, first):
    """The burst's first frame(s) dropped as stale and the next burst before the
    deadline (how a phase out of step began on the two-process bench): the stale ones
    take their place, the burst's last frame completes the set, every later cycle runs
    on its own burst's last frame. Before, the rest began a set that the next burst's
    first frames completed, and every cycle after ran a frame behind."""
    st, kinds = _stale_then_next_burst(sawyer_cfg, lambda idx: idx[:first])
    assert kinds[:K0] == ["set"] * K0
    assert _out_of_step(kinds, K0) == 0, kinds[K0 : K0 + 10]
    assert st.stats.deadline_cycles == 0
    assert st.checks[st.proto.sensor_ids[0]].stats.stale_frames == 1


def test_a_stale_last_frame_runs_no_cycle(sawyer_cfg):
    """A stale frame completes the set but does not run it: the next burst's first frame
    does (early: a deadline cycle, it lacked a fresh frame), and begins the next set."""
    st, kinds = _stale_then_next_burst(sawyer_cfg, lambda idx: idx[-1:])
    assert kinds[K0] == "early"
    assert _out_of_step(kinds, K0 + 1) == 0, kinds[K0 : K0 + 10]
    assert st.stats.deadline_cycles == 1


def test_a_stale_backlog_runs_no_cycle_per_burst(sawyer_cfg):
    """Bursts read so late that every frame is stale run no cycles of their own (the
    node's deadline or timer runs them, as before): one set of stale frames is kept, its
    IDs' later stale frames are dropped, and the first fresh burst runs it (a deadline
    cycle) and then its own set, in step."""
    p = load_protocol(sawyer_cfg)
    st, vs = ControllerStation(Setup(p)), VehicleStation(Setup(p))
    for _ in range(5):
        for cid, data in vs.sensor_frames():
            st.on_frame(cid, data)
    ran = st.stats.cycles
    for _ in range(2):  # (more and the fresh counters jump too far: refused, as before)
        for cid, _data in vs.sensor_frames():
            st.drop_stale(cid)
    assert st.stats.cycles == ran and st.pending == st.required
    fresh = [f for f in vs.sensor_frames() if f[0] in st.required]
    for f in fresh:
        st.on_frame(*f)
    assert st.stats.cycles == ran + 2 and st.stats.deadline_cycles == 1
    assert not st.pending
