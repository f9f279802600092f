#!/usr/bin/env python3
"""Fuzz campaign over the controller's receive path (engine: fpev_can/studies/fuzz_rx.py).

.venv/bin/python tools/fuzz_rx.py [--frames 1000000] [--seed 1] [--config FILE]
"""

import sys

from fpev_can.studies.fuzz_rx import main

if __name__ == "__main__":
    sys.exit(main())
