"""The Textual dashboard, headless (App.run_test and its pilot): panels, keys, live bus."""

from __future__ import annotations

import asyncio
import threading
import time

import can
import pytest

from fpev_can.logio import read_log
from fpev_can.monitor.app import HELP_LINE, MonitorApp
from fpev_can.monitor.model import MonitorModel
from fpev_can.monitor.sources import BusListener, LogPlayer
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.sim.lockstep import run_lockstep_loop
from monitor_logs import write_fault_log
from test_monitor_model import DEMO_LOG, reference

SIZE = (160, 50)


@pytest.fixture(scope="module")
def proto(sawyer_cfg):
    return load_protocol(sawyer_cfg)


def log_app(path, proto, **kw) -> MonitorApp:
    return MonitorApp(LogPlayer.from_file(path), lambda: MonitorModel(Setup(proto)), **kw)


def text(app, selector) -> str:
    return str(app.query_one(selector).render())


def run(coro):
    return asyncio.run(coro)


def test_panels_show_the_recorded_slip_and_keys_work(repo, proto):
    path = repo / "tests" / "data" / DEMO_LOG
    slips = reference(path, "CTRL_SLIP")
    modes = reference(path, "TORQUE_CMD")
    names = {0: "OFF", 1: "PASS_THROUGH", 2: "SLIP_CONTROL", 3: "DEGRADED", 4: "SAFE_STOP"}
    app = log_app(path, proto, autoplay=False)

    async def drive():
        async with app.run_test(size=SIZE) as pilot:
            assert app.source.paused
            t_start = app.source.t_start
            for t, want in (slips[4], slips[17], slips[-1]):
                app.play_to(t - t_start)
                await pilot.pause()
                for w in ("FL", "FR", "RL", "RR"):
                    assert f"slip       {want[f'SLIP_{w}']:.3f}" in text(app, f"#wheel-{w}")
                assert f"{want['SLIP_FL']:.3f}" in app.query_one("#big-slip").value
                screen = app.screen_text()
                assert screen.count(f"slip       {want['SLIP_FL']:.3f}") == 4
                mode = names[[v for tm, v in modes if tm <= t][-1]["MODE"]]
                assert f"mode {mode}" in screen and HELP_LINE in screen
            # seek back one second: the figures are those of the start again
            await pilot.press("left")
            assert app.source.elapsed == 0 and "t   0.00 /" in text(app, "#source")
            assert app.model.figures().messages[-1].frames == 0
            app.play_to(0.3)
            app.source.speed = 0.05  # 0.25 s of log take 5 s: still playing when checked
            await pilot.press("space")
            assert not app.source.paused and "PLAYING" in text(app, "#source")
            await pilot.press("space")
            assert app.source.paused and "PAUSED" in text(app, "#source")
            frames = sum(m.frames for m in app.model.figures().messages)
            assert frames > 1000
            await pilot.press("r")
            assert sum(m.frames for m in app.model.figures().messages) == 0
            assert app.query_one("#wheel-FL").has_class("selected")
            await pilot.press("w")
            assert app.query_one("#wheel-FR").has_class("selected")
            assert not app.query_one("#wheel-FL").has_class("selected")
            assert text(app, "#big-label").startswith("FR slip")
            for _ in range(3):
                await pilot.press("w")
            assert text(app, "#big-label").startswith("FL slip")
            await pilot.press("q")
        return app.return_code

    assert run(drive()) == 0
    assert not app.is_running


def test_fault_list_by_name(tmp_path, sawyer_cfg, proto):
    app = log_app(write_fault_log(tmp_path / "faults.log", sawyer_cfg), proto, autoplay=False)

    async def drive():
        async with app.run_test(size=SIZE) as pilot:
            app.play_to(0.112)  # RL's frames stopped at 0.100
            await pilot.pause()
            vehicle = text(app, "#vehicle")
            assert "faults (3):" in vehicle
            assert "WHEEL_LOST_RL" in vehicle and "LOAD_ENC_RL" in vehicle
            assert "state     DEGRADED" in vehicle
            assert "faults    LOAD_ENC_RL, WHEEL_LOST_RL" in text(app, "#wheel-RL")
            assert "faults    none" in text(app, "#wheel-FR")
            app.play_to(0.2)  # FL's CRC errors at 0.150
            await pilot.pause()
            assert "CRC_ERROR" in text(app, "#vehicle")
            assert "WHEEL_LOST_RL" not in text(app, "#vehicle")
            row = next(line for line in app.screen_text().splitlines() if "WHEEL_FL_ENC" in line)
            # CRC, counter, DLC errors, lost, gaps: the counter jumps over the 3 dropped frames
            assert row.split()[-6:-1] == ["3", "1", "0", "3", "0"]

    run(drive())


def test_silent_bus_says_so_and_the_monitor_never_sends(proto):
    channel = f"monitor-silent-{id(proto)}"
    spy = can.Bus(interface="virtual", channel=channel)
    bus = can.Bus(interface="virtual", channel=channel)
    sent = []
    bus.send = lambda msg, timeout=None: sent.append(msg)
    source = BusListener(bus, f"virtual {channel}")
    app = MonitorApp(source, lambda: MonitorModel(Setup(proto)))

    async def drive():
        async with app.run_test(size=SIZE) as pilot:
            await pilot.pause(0.3)
            assert text(app, "#notice").startswith("no frames from the controller since start")
            for key in ("space", "space", "r", "w", "left", "right"):
                await pilot.press(key)
            await pilot.press("q")

    try:
        run(drive())
    finally:
        source.close()
    assert spy.recv(0.2) is None and sent == []
    spy.shutdown()


def test_live_slip_beside_the_demo_on_the_virtual_bus(tmp_path, sawyer_cfg, proto):
    channel = f"monitor-live-{id(tmp_path)}"
    source = BusListener(can.Bus(interface="virtual", channel=channel), f"virtual {channel}")
    app = MonitorApp(source, lambda: MonitorModel(Setup(proto)))
    log = tmp_path / "demo.log"
    done = threading.Event()
    seen_live = []

    def demo():
        try:
            run_lockstep_loop(Setup(proto), cycles=600, log_path=log, channel=channel)
        finally:
            done.set()

    async def drive():
        async with app.run_test(size=SIZE) as pilot:
            threading.Thread(target=demo, daemon=True).start()
            while not done.is_set():
                await pilot.pause(0.1)
                if app.model.history:
                    seen_live.append(text(app, "#wheel-FL"))
            await pilot.pause(0.3)  # the last frames reach the panels
            return text(app, "#wheel-FL"), app.model.figures()

    try:
        panel, fig = run(drive())
    finally:
        source.close()
    assert seen_live, "no slip shown while the demo ran"
    last = reference(log, "CTRL_SLIP")[-1][1]
    assert f"slip       {last['SLIP_FL']:.3f}" in panel
    frames, _ = read_log(log)
    assert fig.frames_total == len(frames)  # every frame on the bus, none of its own
    assert fig.state == "SLIP_CONTROL" and fig.controller_ever_seen
    assert all(m.crc_errors == 0 for m in fig.messages)


class _AdapterClockBus(can.BusABC):
    """Frames stamped with an adapter's own clock (seconds since its power-on)."""

    def __init__(self) -> None:
        super().__init__(channel="fake")
        self.left = [
            can.Message(timestamp=12.5, arbitration_id=0x100, data=b"\0" * 7, is_extended_id=False)
        ]

    def _recv_internal(self, timeout):
        if self.left:
            return self.left.pop(), False
        time.sleep(timeout or 0)
        return None, False

    def send(self, msg, timeout=None):
        raise AssertionError("the monitor sent a frame")


def test_frames_on_an_adapter_clock_get_the_receive_time():
    before = time.time()
    source = BusListener(_AdapterClockBus(), "fake")
    try:
        deadline = time.monotonic() + 5
        frames = []
        while not frames and time.monotonic() < deadline:
            frames = source.poll()
            time.sleep(0.02)
    finally:
        source.close()
    assert len(frames) == 1 and before <= frames[0].t <= time.time()
