import sys

from fpev_can.cli import main

sys.exit(main())
