"""What the controller service says: fault and state events, silence, status line."""

import io
import logging
import time

import pytest

from fpev_can.cli import main
from fpev_can.core import MODE_DEGRADED, MODE_OFF, MODE_SAFE_STOP, MODE_SLIP_CONTROL
from fpev_can.nodes.events import ServiceReport, fault_events, mode_event
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import (
    CRC_ERROR,
    DRIVER_LOST,
    FAULT_BITS,
    FAULT_NAMES,
    LOAD_ENC,
    SENSOR_IMPLAUSIBLE,
    STALL,
    WHEEL_LOST,
)


def test_fault_events_name_wheel_reason_and_level():
    raised = fault_events(0, 1 << (WHEEL_LOST + 1) | 1 << CRC_ERROR, recovery_cycles=50)
    assert [(e.kind, e.name, e.wheel, e.level) for e in raised] == [
        ("fault raised", "WHEEL_LOST_FR", "FR", logging.ERROR),
        ("fault raised", "CRC_ERROR", None, logging.WARNING),
    ]
    assert "torque ramps to 0" in raised[0].reason
    assert raised[0].message().startswith("fault raised WHEEL_LOST_FR: wheel FR: no valid")
    cleared = fault_events(1 << (LOAD_ENC + 3) | 1 << CRC_ERROR, 1 << CRC_ERROR, 50)
    assert [(e.kind, e.name, e.wheel, e.level, e.reason) for e in cleared] == [
        ("fault cleared", "LOAD_ENC_RR", "RR", logging.INFO, "gone for 50 cycles")
    ]
    assert fault_events(0b1011, 0b1011, 50) == []


def test_every_fault_bit_has_an_event():
    """Each fault bit (SENSOR_IMPLAUSIBLE and STALL too) is logged with a reason, raised
    and cleared; before, bit 18 stopped ``fpev-can run`` with a KeyError."""
    for bit in range(FAULT_BITS):
        (raised,) = fault_events(0, 1 << bit, 10)
        (cleared,) = fault_events(1 << bit, 0, 10)
        assert raised.kind == "fault raised" and raised.name == FAULT_NAMES[bit]
        assert raised.reason and cleared.kind == "fault cleared"
    assert {SENSOR_IMPLAUSIBLE, STALL} <= set(range(FAULT_BITS))


def test_mode_events_fit_their_level_and_say_why():
    assert mode_event(MODE_SLIP_CONTROL, MODE_SLIP_CONTROL, 0) is None
    stop = mode_event(MODE_SLIP_CONTROL, MODE_SAFE_STOP, 1 << DRIVER_LOST)
    assert stop.level == logging.ERROR and stop.name == "SLIP_CONTROL -> SAFE_STOP"
    assert "DRIVER_LOST" in stop.reason
    assert mode_event(MODE_SLIP_CONTROL, MODE_DEGRADED, 1 << LOAD_ENC).level == logging.WARNING
    assert mode_event(MODE_OFF, MODE_SLIP_CONTROL, 0).level == logging.INFO


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def station(sawyer_cfg):
    return ControllerStation(Setup(load_protocol(sawyer_cfg)))


def test_each_change_logged_once_and_flapping_is_summarised(station, caplog):
    clock = FakeClock()
    report = ServiceReport(station, clock=clock, silence_s=1e9)
    caplog.set_level(logging.INFO, logger="fpev_can.controller")
    station.fault_word, station.mode = 1 << CRC_ERROR, MODE_DEGRADED
    for _ in range(3):  # the same state for three cycles: one line each
        report.cycle(station)
    assert [r.getMessage().split(":")[0] for r in caplog.records] == [
        "fault raised CRC_ERROR",
        "state OFF -> DEGRADED",
    ]
    caplog.clear()
    for _ in range(4):  # CRC_ERROR clears and comes back 4 times within a second
        clock.t += 0.1
        station.fault_word = 0
        report.cycle(station)
        station.fault_word = 1 << CRC_ERROR
        report.cycle(station)
    clock.t += 1.0
    station.fault_word = 0
    report.cycle(station)
    assert [r.getMessage() for r in caplog.records] == [
        "fault cleared CRC_ERROR: gone for 50 cycles (8 more changes since the last report)"
    ]


def test_the_last_line_about_a_fault_tells_its_present_state(station, caplog):
    clock = FakeClock()
    report = ServiceReport(station, clock=clock, silence_s=1e9, repeat_s=1.0)
    caplog.set_level(logging.INFO, logger="fpev_can.controller")
    station.fault_word = 1 << CRC_ERROR
    report.cycle(station)
    clock.t += 0.1
    station.fault_word = 0
    report.cycle(station)  # cleared 0.1 s after it was raised: held back
    assert len(caplog.records) == 1
    clock.t += 0.5
    report.idle()
    assert len(caplog.records) == 1
    clock.t += 0.5  # the second is over: the clear is logged
    report.idle()
    assert caplog.records[-1].getMessage() == "fault cleared CRC_ERROR: gone for 50 cycles"


def test_silence_warns_within_a_second_then_at_a_low_rate(station, caplog):
    clock = FakeClock()
    report = ServiceReport(station, clock=clock, silence_s=1.0, repeat_silence_s=10.0)
    caplog.set_level(logging.WARNING, logger="fpev_can.controller")
    for dt in (0.5, 0.5, 2.0, 3.0, 5.0):  # t = 0.5, 1, 3, 6, 11 s
        clock.t += dt
        report.idle()
    warnings = [r for r in caplog.records if "no valid frame received" in r.getMessage()]
    assert len(warnings) == 2 and warnings[0].levelno == logging.WARNING
    assert "in 1.0 s" in warnings[0].getMessage() and "in 11.0 s" in warnings[1].getMessage()


def test_status_line_and_watchdog(station, caplog):
    clock, out, pets = FakeClock(), io.StringIO(), []
    report = ServiceReport(
        station,
        clock=clock,
        status=out,
        silence_s=1e9,
        watchdog=lambda: pets.append(clock.t),
        watchdog_every_s=0.5,
    )
    for _ in range(20):  # 2 s in 0.1 s steps
        clock.t += 0.1
        report.idle()
    assert out.getvalue().count("\r\x1b[Kcycles 0") == 2
    assert len(pets) == 4
    station.fault_word = 1 << CRC_ERROR
    report.cycle(station)  # a log line first clears the status line
    assert out.getvalue().endswith("\r\x1b[K")
    report.close()


def test_run_on_a_silent_bus_warns_and_exits_1(capsys):
    rc = main(["-q", "run", "-i", "virtual", "-c", f"silent-{time.time_ns()}", "--duration", "1.3"])
    assert rc == 1
    text = capsys.readouterr().err
    assert text.count("no valid frame received in") == 1
    assert "no valid frame received during the whole run" in text
    assert "fault raised DRIVER_LOST" in text and "state OFF -> SAFE_STOP" in text


def test_progress_bar_and_numbers_only_for_people(monkeypatch):
    from fpev_can.commands._helpers import human_number, progress_bar

    with progress_bar(10, "x") as bar:  # pytest's stdout is not a terminal
        assert bar.disable
    monkeypatch.setattr("sys.stdout", type("Tty", (io.StringIO,), {"isatty": lambda s: True})())
    bar = progress_bar(10, "x", file=io.StringIO())
    assert not bar.disable
    bar.close()
    assert [human_number(v) for v in (12345, 0.0123456, 1817.4, True, "ice", None)] == [
        "12,345",
        "0.0123",
        "1,817",
        "True",
        "ice",
        "None",
    ]
