#!/usr/bin/env bash
# Re-record tests/data/demo_lockstep.log, the process-replay fixture. Do this on purpose
# only: when the controller's behaviour changes, tests/test_replay.py fails until the
# recording is renewed (and the change is explained in the commit).
set -euo pipefail
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
.venv/bin/fpev-can -q demo --duration 0.3 --out "$tmp" --log tests/data/demo_lockstep.log
rm -rf "$tmp"
wc -l tests/data/demo_lockstep.log
