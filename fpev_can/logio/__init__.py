"""CAN log reading and writing: the input layer of the offline replay.

:mod:`~fpev_can.logio.reader` picks a reader by format (``read_log``),
:mod:`~fpev_can.logio.candump` reads candump text, :mod:`~fpev_can.logio.pycan` every
other format through python-can, :mod:`~fpev_can.logio.frames` holds the columnar frames
and the read report, :mod:`~fpev_can.logio.writer` writes any format through python-can.
"""

from fpev_can.logio.frames import BadLine, Frames, ReadReport
from fpev_can.logio.reader import FORMATS, read_log, sniff_format
from fpev_can.logio.writer import LOG_SUFFIXES, TrafficLog, open_log_writer

__all__ = [
    "FORMATS",
    "LOG_SUFFIXES",
    "BadLine",
    "Frames",
    "ReadReport",
    "TrafficLog",
    "open_log_writer",
    "read_log",
    "sniff_format",
]
