"""One module per ``fpev-can`` subcommand.

Each module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``;
:mod:`fpev_can.cli` discovers them, so adding a subcommand touches no other file.
"""
