"""The simulated vehicle behind the DBC: plant, sensor frames out, torque frames in.

:class:`VehicleStation` is pure (frames in, frames out); :func:`run_vehicle` is the shell
that puts it on a bus, either at 1 kHz wall clock or in lockstep: cycle k+1 is computed
only after the torque command of cycle k arrived, so the closed loop is deterministic on
any CPU, however slow.
"""

from __future__ import annotations

import array
import csv
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from fpev_can.config import TorqueStep
from fpev_can.control.slip_target import NO_SLIP_TARGET
from fpev_can.errors import DbcError
from fpev_can.nodes.realtime import RateKeeper
from fpev_can.nodes.setup import Setup
from fpev_can.physics.vehicle import VehiclePlant
from fpev_can.sim.scenario import DriverProfile
from fpev_can.vehicles.bound import period_cycles
from fpev_can.vehicles.integrity import COUNTER_WRAP
from fpev_can.vehicles.vehicle_frames import VehicleFrames

log = logging.getLogger("fpev_can.vehicle")
Frame = tuple[int, bytes]


@dataclass
class VehicleStats:
    cycles: int = 0
    frames_tx: int = 0
    torque_frames: int = 0
    torque_rejected: int = 0
    lockstep_timeouts: int = 0
    overruns: int = 0
    max_lag_s: float = 0.0


class TruthRecord:
    """The true trajectory, one row per cycle, kept as raw doubles (nothing for the GC)."""

    def __init__(self, header: list[str]) -> None:
        self.header = header  # "surface" is stored as an index into ``surfaces``
        self.surfaces: list[str] = []
        self._data = array.array("d")

    def add(self, values: list[float], surface: str) -> None:
        if surface not in self.surfaces:
            self.surfaces.append(surface)
        self._data.extend(values)
        self._data.append(self.surfaces.index(surface))

    def __len__(self) -> int:
        return len(self._data) // len(self.header)

    def table(self) -> np.ndarray:
        """All rows as an array of shape (cycles, columns)."""
        return np.frombuffer(self._data, dtype=float).reshape(-1, len(self.header))

    def column(self, name: str) -> np.ndarray:
        return self.table()[:, self.header.index(name)]

    def write_csv(self, path: Path) -> None:
        table = self.table()
        i_surf = self.header.index("surface")
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(self.header)
            for row in table.tolist():
                row[i_surf] = self.surfaces[int(row[i_surf])]
                w.writerow(row)


class VehicleStation:
    """Plant plus frame encoding of its sensors and decoding of torque commands."""

    def __init__(self, setup: Setup) -> None:
        """The simulated car of ``setup``: its plant and scenario from the setup's
        configuration, its frames on the setup's protocol."""
        cfg, protocol = setup.cfg, setup.protocol
        if not protocol.outputs.torque_messages or protocol.inputs.driver_torque is None:
            raise DbcError(
                f"{protocol.profile_source}: outputs.torque, inputs.driver_torque: "
                "the simulated vehicle needs a driver request and torque commands "
                "(this profile is observe only)"
            )
        self.cfg = cfg
        self.proto = protocol
        #: The frames this node sends and reads, on the controller's protocol.
        self.vehicle_frames = VehicleFrames(protocol)
        self.plant = VehiclePlant(cfg)
        self.driver = DriverProfile(cfg.scenario.driver)
        self.ts = cfg.estimator.sample_time_s
        self.n = protocol.n
        self.torque = [0.0] * self.n
        #: The friction brake requests last received, per wheel (N m).
        self.friction = [0.0] * self.n
        self.cycle = 0
        #: The sensor messages the profile binds, each sent every ``periods[id]`` cycles.
        self.sensor_msgs = list(dict.fromkeys([*protocol.wheel_messages, protocol.accel_message]))
        self.periods = protocol.periods
        self.counters = {mc.frame_id: 0 for mc in self.sensor_msgs}
        self.any_speed = any(w.speed is not None for w in protocol.wheels)
        self.driver_counter = 0
        self.driver_every = period_cycles(
            protocol.profile, self.ts, protocol.driver_message
        ) or max(1, int(round(5e-3 / self.ts)))
        #: The brake request's and the regenerative limit's messages (None: not bound),
        #: each sent every ``*_every`` cycles with its own counter.
        self.brake_every = self._every(protocol.inputs.brake_message)
        regen = protocol.inputs.regen_limit
        self.regen_every = self._every(regen.mc if regen is not None else None)
        self.brake_counter = self.regen_counter = 0
        self.friction_ids = frozenset(mc.frame_id for mc in protocol.outputs.friction_messages)
        self.torque_ids = frozenset(mc.frame_id for mc in protocol.outputs.torque_messages)
        self.last_counter: dict[int, int | None] = dict.fromkeys(self.torque_ids)
        self.torque_seen: set[int] = set()
        self.stats = VehicleStats()
        names = [
            f"{q}_{w}"
            for q in ("omega", "slip", "torque", "motor", "friction")
            for w in protocol.wheel_names
        ]
        self.truth = TruthRecord(
            ["t", "speed", "distance", "accel", *names, "driver_torque", "surface"]
        )
        self._got_torque = False

    def _every(self, mc) -> int:
        return 0 if mc is None else self.periods[mc.frame_id]

    @property
    def got_torque(self) -> bool:
        """True once this cycle's valid torque command arrived (since :meth:`sensor_frames`)."""
        return self._got_torque

    def sensor_frames(self) -> list[Frame]:
        """This cycle's frames: the driver request at its own rate, then each sensor
        message the profile binds (wheels, acceleration) on the cycles it is due."""
        p, sens = self.proto, self.plant.sensors()
        frames = []
        step = self.driver.at(self.cycle * self.ts)
        if self.cycle % self.driver_every == 0:  # the VCU's request leads the sensor set
            frames.append(
                (
                    p.driver_message.frame_id,
                    self.vehicle_frames.encode_driver(
                        step.torque_nm, NO_SLIP_TARGET, step.slip_control, self.driver_counter
                    ),
                )
            )
            self.driver_counter = (self.driver_counter + 1) & COUNTER_WRAP
        frames += self._brake_frames(step)
        speeds = self.plant.true_state().wheel_speed_radps if self.any_speed else [0.0] * self.n
        accel = [sens.accel_x_mps2, sens.accel_y_mps2, sens.yaw_rate_radps]
        for mc in self.sensor_msgs:
            fid = mc.frame_id
            if self.cycle % self.periods[fid]:
                continue
            c = self.counters[fid]
            frames.append(
                (
                    fid,
                    self.vehicle_frames.encode_sensor_message(
                        mc, sens.load_counts, sens.motor_counts, speeds, accel, c
                    ),
                )
            )
            self.counters[fid] = (c + 1) & COUNTER_WRAP
        self.stats.frames_tx += len(frames)
        self._got_torque = False
        self.torque_seen.clear()
        return frames

    def _brake_frames(self, step: TorqueStep) -> list[Frame]:
        """The brake request (no target of its own) and the battery's regenerative limit
        (none: the top of its range) on the cycles they are due."""
        p, frames = self.proto, []
        if self.brake_every and self.cycle % self.brake_every == 0:
            assert p.inputs.brake_message is not None
            data = self.vehicle_frames.encode_brake(
                step.brake_decel_mps2, 0.0, NO_SLIP_TARGET, self.brake_counter
            )
            frames.append((p.inputs.brake_message.frame_id, data))
            self.brake_counter = (self.brake_counter + 1) & COUNTER_WRAP
        if self.regen_every and self.cycle % self.regen_every == 0:
            assert p.inputs.regen_limit is not None
            limit = math.inf if step.regen_limit_nm is None else step.regen_limit_nm
            frames.append(
                (
                    p.inputs.regen_limit.mc.frame_id,
                    self.vehicle_frames.encode_regen(limit, self.regen_counter),
                )
            )
            self.regen_counter = (self.regen_counter + 1) & COUNTER_WRAP
        return frames

    def on_frame(self, can_id: int, data: bytes) -> bool:
        """Take a received frame; True when it completes this cycle's valid torque
        command (every torque message the profile binds). A friction brake frame with a
        valid checksum sets the brakes' requests (the brake unit holds them until the
        next)."""
        if can_id in self.friction_ids:
            friction = self.vehicle_frames.decode_friction(can_id, data)
            if friction is None:
                self.stats.torque_rejected += 1
            else:
                for i, f in friction.items():
                    self.friction[i] = f
            return False
        if can_id not in self.torque_ids:
            return False
        decoded = self.vehicle_frames.decode_torque(can_id, data)
        if decoded is None or (decoded[2] is not None and decoded[2] == self.last_counter[can_id]):
            self.stats.torque_rejected += 1  # the inverters check checksum and counter too
            return False
        torques, _mode, counter = decoded
        self.last_counter[can_id] = counter
        for i, t in torques.items():
            self.torque[i] = t
        self.stats.torque_frames += 1
        self.torque_seen.add(can_id)
        if len(self.torque_seen) < len(self.torque_ids):
            return False
        self._got_torque = True
        return True

    def advance(self) -> None:
        """Record the true state of this cycle, then step the plant under the torque."""
        st = self.plant.true_state()
        step = self.driver.at(self.cycle * self.ts)
        self.truth.add(
            [
                st.time_s,
                st.speed_mps,
                st.distance_m,
                st.accel_mps2,
                *st.wheel_speed_radps,
                *st.slip,
                *self.torque,
                *st.motor_torque_nm,
                *st.friction_torque_nm,
                step.torque_nm,
            ],
            st.surface,
        )
        limit = step.regen_limit_nm
        self.plant.step(
            self.torque,
            self.friction if self.friction_ids else None,
            math.inf if limit is None else limit,
        )
        self.cycle += 1
        self.stats.cycles += 1


def run_vehicle(
    station: VehicleStation,
    bus: can.BusABC,
    *,
    cycles: int,
    lockstep: bool,
    lockstep_timeout_s: float = 2.0,
    stop=None,
    on_cycle=None,
) -> VehicleStats:
    """Drive ``station`` on ``bus`` for ``cycles`` cycles (wall clock or lockstep)."""
    ts = station.ts
    st = station.stats
    # absolute schedule; far behind (10 periods), restart from now instead of bursting.
    # No spinning before a deadline: in a shared interpreter a spin takes the GIL from the
    # controller; the kernel's wake-up is some 50-100 us late, which the schedule absorbs.
    rate = RateKeeper(ts, resync_after_s=10 * ts)
    for _ in range(cycles):
        if stop is not None and stop.is_set():
            break
        for can_id, data in station.sensor_frames():
            bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        if lockstep:
            deadline = time.perf_counter() + lockstep_timeout_s
            while not station.got_torque:
                left = deadline - time.perf_counter()
                if left <= 0:
                    st.lockstep_timeouts += 1
                    log.warning(
                        "cycle %d: no torque command within %.1f s, keeping the last",
                        station.cycle,
                        lockstep_timeout_s,
                    )
                    break
                msg = bus.recv(timeout=left)
                if msg is not None and not msg.is_error_frame:
                    station.on_frame(msg.arbitration_id, bytes(msg.data))
        else:
            # take whatever torque arrived, then wait for the next period (no bursts)
            while True:
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    break
                if not msg.is_error_frame:
                    station.on_frame(msg.arbitration_id, bytes(msg.data))
        station.advance()
        if on_cycle is not None:
            on_cycle(station)
        if not lockstep and rate.keep_time():
            st.overruns, st.max_lag_s = rate.missed, rate.max_lag_s
    return st
