"""The rate keeper's schedule, on a fake clock (no wall-clock assertions)."""

from __future__ import annotations

import pytest

from fpev_can.nodes.realtime import RateKeeper


class FakeClock:
    """A clock that moves only when told to; ``sleep`` advances it and records the wait."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t += s


def keeper(clock: FakeClock, period: float = 0.001, **kw) -> RateKeeper:
    return RateKeeper(period, clock=clock, sleep=clock.sleep, **kw)


def test_deadlines_advance_by_the_period_and_sleep_fills_the_rest():
    clock = FakeClock()
    rk = keeper(clock)
    assert rk.next_deadline == pytest.approx(100.001)
    for k in range(1, 6):
        clock.t += 0.0004  # the frame's work
        assert rk.keep_time() is False
        assert clock.t == pytest.approx(100.0 + k * 0.001)
        assert rk.next_deadline == pytest.approx(100.0 + (k + 1) * 0.001)
    assert rk.frame == 5 and rk.missed == 0
    assert clock.slept == pytest.approx([0.0006] * 5)


def test_a_late_frame_counts_a_miss_and_does_not_drift():
    clock = FakeClock()
    rk = keeper(clock)
    clock.t += 0.0025  # frame 1 overruns into frame 3's period
    assert rk.keep_time() is True
    assert rk.missed == 1 and rk.max_lag_s == pytest.approx(0.0015)
    assert clock.slept == []  # no sleep after a late frame
    # the next deadlines stay on the original grid: 100.002 (missed too), then 100.003
    assert rk.next_deadline == pytest.approx(100.002)
    assert rk.keep_time() is True and rk.missed == 2
    assert rk.keep_time() is False
    assert clock.t == pytest.approx(100.003)
    assert rk.next_deadline == pytest.approx(100.004)
    assert rk.resyncs == 0


def test_far_behind_the_schedule_restarts_from_now():
    clock = FakeClock()
    rk = keeper(clock, resync_after_s=0.010)
    clock.t += 0.050
    assert rk.keep_time() is True
    assert rk.resyncs == 1 and rk.missed == 1 and rk.max_lag_s == pytest.approx(0.049)
    assert rk.next_deadline == pytest.approx(clock.t + 0.001)  # no burst of 49 frames
    clock.t += 0.0002
    assert rk.keep_time() is False and rk.missed == 1


def test_monitor_time_never_sleeps_and_takes_the_callers_now():
    clock = FakeClock()
    rk = keeper(clock, start_s=5.0, resync_after_s=0.001)
    assert rk.next_deadline == pytest.approx(5.001)
    assert rk.remaining(now=5.0004) == pytest.approx(0.0006)
    assert rk.monitor_time(now=5.0008) is False  # early: closed, but no sleep
    assert clock.slept == [] and rk.next_deadline == pytest.approx(5.002)
    assert rk.monitor_time(now=5.0025) is True  # 0.5 ms late: stays on the grid
    assert rk.next_deadline == pytest.approx(5.003)
    assert rk.monitor_time(now=5.010) is True  # 7 ms late: restarts from now
    assert rk.next_deadline == pytest.approx(5.011)


def test_reset_moves_the_schedule():
    clock = FakeClock()
    rk = keeper(clock, period=0.01)
    rk.reset(200.0)
    assert rk.next_deadline == pytest.approx(200.01)
    clock.t = 300.0
    rk.reset()
    assert rk.remaining() == pytest.approx(0.01)


@pytest.mark.parametrize("period", [0.0, -1.0, float("nan")])
def test_a_period_must_be_positive(period):
    with pytest.raises(ValueError, match="period"):
        RateKeeper(period)
