"""The output rule on the decoded bytes of every frame, whatever legal DBC layout carries
the torque: random torque messages (one, two or four), signal positions, byte orders,
signedness, scales, offsets, units and profile signs, driven by random inputs. Each
frame is decoded by cantools (not by the encoder that wrote it)."""

from __future__ import annotations

import math
import re

import cantools
import pytest
import yaml
from hypothesis import HealthCheck, given, settings, target
from hypothesis import strategies as st

from fpev_can.canbus import DEFAULT_DBC
from fpev_can.canbus.codec import Codec
from fpev_can.canbus.tx_check import bit_positions
from fpev_can.nodes.setup import Setup
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import output_rule_violation
from fpev_can.vehicles.profile import DEFAULT_PROFILE, profile_from_dict
from fpev_can.vehicles.protocol import Protocol
from fpev_can.vehicles.vehicle_frames import VehicleFrames

WHEELS = ("FL", "FR", "RL", "RR")
#: Grids on which 500 Nm lies exactly (a grid rounding above the limit is refused).
SCALES_NM = (0.05, 0.1, 0.125, 0.2, 0.25, 0.5, 1.0, 2.0, 2.5, 4.0, 5.0, 10.0, 20.0)
TORQUE_MAX = 500.0
FRAME_IDS = (0x20, 0x22, 0x23, 0x24)  # 0x21: the packaged BRAKE_CMD


def _place(draw, taken: set[int], length: int, big_endian: bool) -> int:
    """A start bit whose field fits the 8 bytes and misses every taken bit."""
    free = []
    for start in range(64):
        bits = bit_positions(start, length, big_endian)
        if all(0 <= b < 64 for b in bits) and not taken.intersection(bits):
            free.append(start)
    if not free:
        from hypothesis import reject

        reject()
    start = free[draw(st.integers(0, min(len(free) - 1, 3)))]  # packed, mostly
    taken.update(bit_positions(start, length, big_endian))
    return start


def _sg(name, start, length, big_endian, signed, scale, offset, lo, hi, unit) -> str:
    order, sign = "0" if big_endian else "1", "-" if signed else "+"
    return (
        f" SG_ {name} : {start}|{length}@{order}{sign} ({scale!r},{offset!r}) "
        f'[{lo!r}|{hi!r}] "{unit}" WHEELS'
    )


@st.composite
def layouts(draw):
    """(DBC text, profile data, {wheel: (message, signal, factor to Nm, Nm step)})."""
    n_msgs = draw(st.sampled_from((1, 2, 4)))
    owner = [k % n_msgs for k in range(4)]
    if n_msgs == 2:
        owner = draw(st.permutations(owner))
    blocks, bound = [], {}
    for k in range(n_msgs):
        taken: set[int] = set()
        crc_byte = draw(st.integers(0, 7))
        lines = [_sg("CRC", 8 * crc_byte, 8, False, False, 1, 0, 0, 255, "")]
        taken.update(range(8 * crc_byte, 8 * crc_byte + 8))
        for name in ("COUNTER", "MODE"):
            be = draw(st.booleans())
            lines.append(_sg(name, _place(draw, taken, 4, be), 4, be, False, 1, 0, 0, 15, ""))
        for w in (w for w, o in zip(WHEELS, owner, strict=True) if o == k):
            be, signed = draw(st.booleans()), draw(st.booleans())
            # one message carries four wheels in 48 bits: 12 bits each at most
            step_nm = draw(st.sampled_from([s for s in SCALES_NM if n_msgs > 1 or s >= 0.25]))
            unit, unit_factor = draw(st.sampled_from((("Nm", 1.0), ("kNm", 1000.0))))
            sign = draw(st.sampled_from((1.0, -1.0)))
            scale = step_nm / unit_factor
            extra = draw(st.integers(0, 0 if n_msgs == 1 else 2))
            length = math.ceil(math.log2(TORQUE_MAX / step_nm + 3)) + 1 + extra
            shift = draw(st.integers(-2, 2))  # the grid moved by whole steps: 0 stays on it
            half = 1 << (length - 1)
            raw_lo, raw_hi = (-half, half - 1) if signed else (0, 2 * half - 1)
            offset = (shift - (0 if signed else half)) * scale
            lo, hi = raw_lo * scale + offset, raw_hi * scale + offset
            start = _place(draw, taken, length, be)
            lines.append(_sg(f"T_{w}", start, length, be, signed, scale, offset, lo, hi, unit))
            bound[w] = (f"TQ{k}", f"T_{w}", unit_factor * sign, step_nm)
        blocks.append(f"BO_ {FRAME_IDS[k]} TQ{k}: 8 FPEV_CTRL\n" + "\n".join(lines) + "\n")
    profile = yaml.safe_load(DEFAULT_PROFILE.read_text())
    profile["outputs"]["torque"] = {
        w: {"message": m, "signal": s, "scale": f / abs(f)} for w, (m, s, f, _) in bound.items()
    }
    profile["outputs"]["mode"] = [{"message": f"TQ{k}", "signal": "MODE"} for k in range(n_msgs)]
    return _dbc_with(blocks), profile, bound


def _dbc_with(blocks: list[str]) -> str:
    """The packaged DBC with TORQUE_CMD replaced by ``blocks``."""
    text = DEFAULT_DBC.read_text()
    text = re.sub(r"BO_ 32 TORQUE_CMD:.*?\n\n", "".join(b + "\n" for b in blocks), text, flags=re.S)
    text = re.sub(r'(CM_ (BO_|SG_) 32 |BA_ "GenMsgCycleTime" BO_ 32 ).*\n', "", text)
    return text.replace("BU_: ", "BU_: WHEELS ", 1)


#: One cycle's inputs: wheel speeds, lost frames (bits 0-3 wheels, 4 accel; mostly none),
#: the driver's request (None: no frame this cycle) and what else happens.
CYCLE = st.tuples(
    st.lists(st.floats(0, 60), min_size=4, max_size=4),
    st.sampled_from((0,) * 12 + (1, 2, 4, 8, 16, 31)),
    st.one_of(st.floats(-TORQUE_MAX, TORQUE_MAX), st.sampled_from((300.0, 450.0, 0.0, None))),
    st.sampled_from(("",) * 30 + ("silence", "bus", "late")),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layout=layouts(), cycles=st.lists(CYCLE, min_size=60, max_size=160))
def test_every_frame_of_any_legal_layout_obeys_the_rule(layout, cycles, sawyer_cfg):
    text, profile_data, bound = layout
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    profile = profile_from_dict(profile_data, "random layout")
    p = Protocol(Codec(db), sawyer_cfg, "random.dbc", profile, "random layout")
    st_ = ControllerStation(Setup(p))
    step_max = sawyer_cfg.controller.torque_rate_max_nm_per_s * sawyer_cfg.estimator.sample_time_s
    torque_ids = {mc.frame_id for mc in p.outputs.torque_messages}
    counters = [0] * 6
    angle = [0.0] * 4
    driver = [0.0]  # the request the station has (the last one sent, as decoded)
    prev = dict.fromkeys(WHEELS, 0.0)
    violations: list[str] = []
    peak = [0.0]

    def count(j: int) -> int:
        counters[j] = (counters[j] + 1) & 0xF
        return counters[j]

    def check(frames) -> None:
        for fid, data in frames:
            if fid not in torque_ids:
                continue
            values = db.decode_message(fid, data, decode_choices=False)
            mode = values["MODE"]
            for w, (message, signal, factor, step_nm) in bound.items():
                if db.get_message_by_name(message).frame_id != fid:
                    continue
                t = values[signal] * factor
                # the rate between two decoded values: each rounded by half a step
                why = output_rule_violation(
                    prev[w], t, driver[0], TORQUE_MAX * (1 + 1e-12), step_max, tol=step_nm
                )
                if t > max(driver[0], 0.0) + step_nm / 2 * (1 + 1e-9):  # one value: half a step
                    why = f"{t} Nm above the driver's {driver[0]} and half a step"
                if mode == 4 and t != 0.0:
                    why = f"{t} Nm in safe stop"
                if why:
                    violations.append(f"{w} ({message}.{signal}): {why}")
                prev[w] = t
                peak.append(t)

    def feed(fid: int, data: bytes) -> None:
        check(st_.on_frame(fid, data))

    for speeds, lost, request, extra in cycles:
        if request is not None:
            payload = VehicleFrames(p).encode_driver(request, 0.2, True, count(5))
            # the request as the frame carries it (DRIVER_REQ's own 0.02 Nm grid)
            driver[0] = db.decode_message(p.driver_message.frame_id, payload)["TORQUE_DEMAND"]
            feed(p.driver_message.frame_id, payload)
        for i in range(4):
            angle[i] += speeds[i] * 0.001
            load = math.floor(angle[i] * 2**20 / math.tau) % 2**20
            motor = math.floor(angle[i] * 7 * 2**16 / math.tau) % 2**16
            if not lost >> i & 1:
                feed(p.wheel_ids[i], VehicleFrames(p).encode_wheel(i, load, motor, count(i)))
        if not lost >> 4 & 1:
            feed(p.accel_message.frame_id, VehicleFrames(p).encode_accel(0.5, 0.0, 0.0, count(4)))
        if extra == "silence":
            for _ in range(12):
                check(st_.on_deadline())
        elif extra == "late" or lost:
            check(st_.on_deadline())
        elif extra == "bus":
            st_.inputs_lost()
    target(max(peak), label="largest torque sent")
    assert not violations, violations[:5]
    assert st_.stats.frames_refused == 0


def test_the_layouts_are_legal_for_cantools_and_cover_the_cases():
    """The strategy's layouts load with cantools strict (no overlap) and span one to four
    torque messages in both byte orders (a check on the strategy itself)."""
    seen = set()

    @settings(max_examples=60, deadline=None)
    @given(layout=layouts())
    def collect(layout):
        text, _, _ = layout
        db = cantools.database.load_string(text, database_format="dbc", strict=True)
        torque = [m for m in db.messages if m.name.startswith("TQ")]
        seen.add(len(torque))
        for m in torque:
            for s in m.signals:
                seen.add(s.byte_order)

    collect()
    assert {1, 2, 4, "big_endian", "little_endian"} <= seen


@pytest.mark.parametrize("n", [1, 4])
def test_a_fixed_layout_drives_torque(n, sawyer_cfg):
    """Not only zeros: on a random-style layout the station does command torque (so the
    property above checks real commands)."""
    from fpev_can.nodes.vehicle import VehicleStation

    blocks = []
    lines = [
        _sg("CRC", 0, 8, False, False, 1, 0, 0, 255, ""),
        _sg("COUNTER", 8, 4, False, False, 1, 0, 0, 15, ""),
    ]
    lines.append(_sg("MODE", 15, 4, True, False, 1, 0, 0, 15, ""))
    for k in range(n):
        sigs = list(lines)
        for j, w in enumerate(WHEELS[k::n]):
            sigs.append(
                _sg(f"T_{w}", 16 + 12 * j, 12, False, True, 0.25, 0.0, -512.0, 511.75, "Nm")
            )
        blocks.append(f"BO_ {FRAME_IDS[k]} TQ{k}: 8 FPEV_CTRL\n" + "\n".join(sigs) + "\n")
    db = cantools.database.load_string(_dbc_with(blocks), database_format="dbc", strict=True)
    data = yaml.safe_load(DEFAULT_PROFILE.read_text())
    data["outputs"]["torque"] = {
        w: {"message": f"TQ{i % n}", "signal": f"T_{w}"} for i, w in enumerate(WHEELS)
    }
    data["outputs"]["mode"] = [{"message": f"TQ{k}", "signal": "MODE"} for k in range(n)]
    p = Protocol(Codec(db), sawyer_cfg, "fixed.dbc", profile_from_dict(data), "fixed")
    st_, vs = ControllerStation(Setup(p)), VehicleStation(Setup(p))
    peak = 0.0
    for _ in range(100):
        for cid, payload in vs.sensor_frames():
            for fid, out in st_.on_frame(cid, payload):
                vs.on_frame(fid, out)
                if fid in FRAME_IDS[:n]:
                    values = db.decode_message(fid, out)
                    peak = max(peak, *(v for k, v in values.items() if k.startswith("T_")))
        vs.advance()
    assert peak > 200
