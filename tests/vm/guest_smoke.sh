#!/bin/bash
# VM step "smoke" (runs inside the guest, as root, vcan0 already up; see conftest.py).
# can-utils and python-can's socketcan interface, both ways on vcan0. Writes to
# $FPEV_STEP_OUT: link.txt, candump.log (candump -L), python_can.json, played.log (what
# canplayer put on vcan0 from tests/data/demo_lockstep.log). The host-side
# assertions are in test_vm_smoke.py.
# vm-timeout: 150
set -euo pipefail
out="$FPEV_STEP_OUT"
ip -d link show vcan0 > "$out/link.txt"

candump -L vcan0 > "$out/candump.log" 2> "$out/candump.err" &
dump=$!
trap 'kill $dump 2>/dev/null || true' EXIT
# Wait until candump has opened its CAN socket, then give it time to bind.
for _ in $(seq 100); do
    ls -l "/proc/$dump/fd" 2>/dev/null | grep -q 'socket:' && break || sleep 0.1
done
sleep 0.5

# can-utils -> candump
cansend vcan0 123#DEADBEEF
cansend vcan0 1F334455#1122334455667788
cansend vcan0 7FF#

# python-can -> candump, cansend -> python-can, python-can -> python-can
python - "$out/python_can.json" <<'PY'
import json, subprocess, sys, time
import can

result = {"python_can": can.__version__, "sent": [], "received_from_cansend": [],
          "received_from_python": [], "errors": []}

def frame(m):
    return {"id": m.arbitration_id, "ext": m.is_extended_id, "data": m.data.hex().upper()}

def recv_id(bus, want, timeout=20.0):
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        m = bus.recv(left)
        if m is not None and m.arbitration_id == want:
            return m
    return None

try:
    with can.Bus(interface="socketcan", channel="vcan0") as a, \
         can.Bus(interface="socketcan", channel="vcan0") as b:
        for mid, ext, data in ((0x321, False, b"\x01\x02"),
                               (0x18FF50E5, True, bytes(range(8))),
                               (0x0A0, False, b"")):
            a.send(can.Message(arbitration_id=mid, is_extended_id=ext, data=data))
            result["sent"].append({"id": mid, "ext": ext, "data": data.hex().upper()})
        for want in (0x321, 0x18FF50E5, 0x0A0):
            m = recv_id(b, want)
            if m is None:
                result["errors"].append(f"second python-can bus did not get 0x{want:X}")
            else:
                result["received_from_python"].append(frame(m))
        for spec, want in (("456#CAFE", 0x456), ("1ABCDE00#0011223344556677", 0x1ABCDE00)):
            subprocess.run(["cansend", "vcan0", spec], check=True)
            m = recv_id(a, want)
            if m is None:
                result["errors"].append(f"python-can did not get cansend {spec}")
            else:
                result["received_from_cansend"].append(frame(m))
except Exception as exc:  # reported to the host test, which fails with it
    result["errors"].append(f"{type(exc).__name__}: {exc}")
with open(sys.argv[1], "w") as f:
    json.dump(result, f, indent=1)
sys.exit(1 if result["errors"] else 0)
PY

sleep 0.5
kill "$dump"; wait "$dump" 2>/dev/null || true
echo "candump captured $(wc -l < "$out/candump.log") frames"

# can-utils canplayer plays a log the project wrote (the process-replay fixture, candump
# -L format) onto vcan0 at its own pace; candump records what went on the wire (line
# buffered, with an 8 MiB receive buffer: under emulation it writes slower than the
# bursts come, and killed half a second after canplayer it had not written the last
# hundreds of frames), stopped once it holds them all or after 30 s
src="$FPEV_REPO/tests/data/demo_lockstep.log"
stdbuf -oL candump -L -r 8388608 vcan0 > "$out/played.log" 2> "$out/played.err" &
dump=$!
for _ in $(seq 100); do
    ls -l "/proc/$dump/fd" 2>/dev/null | grep -q 'socket:' && break || sleep 0.1
done
sleep 0.5
canplayer -I "$src" vcan0=vcan0
for _ in $(seq 150); do
    [ "$(wc -l < "$out/played.log")" -ge "$(wc -l < "$src")" ] && break || sleep 0.2
done
kill "$dump"; wait "$dump" 2>/dev/null || true
trap - EXIT
echo "canplayer played $(wc -l < "$out/played.log") frames"
