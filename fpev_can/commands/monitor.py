"""Live view of a running controller, in a terminal or a browser (Textual).

Per wheel: slip estimate and target, wheel speed, driver and commanded torque, its
faults; for the vehicle: mode and state, the fault list by name, speed estimate, deadline
misses, frames, rates and receive errors per message, bus load against the DBC's worst
case, and a plot of the last seconds of slip. Source: a live bus (python-can's bus
options, as ``run`` takes them; it only listens, never sends) or a recorded log
(``--log``, any format ``replay`` reads) at its pace (``--speed``); the bus is the
packaged FPEV4 one or the vehicle profile's (``--vehicle``: its wheels, messages and
signals; an observe-only profile shows the sensors). Keys: q quit, space pause, r reset
counters, w next wheel large, left/right seek a log by 1 s.

For scripts: ``--snapshot-after S`` prints the screen after S seconds of input as plain
text (``--snapshot-svg FILE`` also as SVG) and exits 0; ``--json`` prints the figures as
one JSON object per second. ``--web`` serves the same app to a browser (textual-serve),
on 127.0.0.1 unless ``--host`` names another address: one app process per open page,
ended when the page closes, at most ``--max-pages`` pages, Host and Origin checked, no
request beyond the machine (:mod:`fpev_can.monitor.web`).
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import logging
import os
import shlex
import socket
import sys
from pathlib import Path

from fpev_can.commands._helpers import add_bus_arguments, bus_options
from fpev_can.commands.dbc_report import DEFAULT_BITRATE
from fpev_can.errors import FpevError

NAME = "monitor"
HELP = "live view of the controller (terminal or --web), from a bus or a --log"
log = logging.getLogger("fpev_can.monitor")

#: Seconds the app processes get to end on SIGTERM before SIGKILL.
CHILD_STOP_S = 3.0
#: Options of the parent that the browser's app process does not take again.
_WEB_ONLY = ("web", "host", "port", "max_pages")
#: Open pages ``--web`` serves at once by default (each is an app process, ~150 MB).
MAX_PAGES = 3


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument(
        "--log",
        type=Path,
        default=None,
        metavar="FILE",
        help="play a recorded log (candump, .asc, .blf, .trc, .csv, ...) "
        "instead of listening on a bus",
    )
    p.add_argument(
        "--speed",
        type=_positive,
        default=1.0,
        help="log playback speed, times the recorded pace (default: 1)",
    )
    p.add_argument(
        "--duration",
        type=_positive,
        default=None,
        metavar="S",
        help="stop after S seconds of input",
    )
    out = p.add_mutually_exclusive_group()
    out.add_argument(
        "--snapshot-after",
        type=float,
        default=None,
        metavar="S",
        help="print the screen as plain text after S seconds of input, exit 0",
    )
    out.add_argument(
        "--json",
        action="store_true",
        help="print the figures as one JSON object per second instead of drawing",
    )
    out.add_argument(
        "--web", action="store_true", help="serve the dashboard as a web page (textual-serve)"
    )
    p.add_argument(
        "--snapshot-svg",
        type=Path,
        default=None,
        metavar="FILE",
        help="with --snapshot-after: also write the screen as SVG",
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="--web: address to listen on (default: %(default)s, loopback only)",
    )
    p.add_argument("--port", type=int, default=8000, help="--web: port (default: %(default)s)")
    p.add_argument(
        "--max-pages",
        type=int,
        default=MAX_PAGES,
        metavar="N",
        help="--web: open pages served at once, one app process each (default: %(default)s)",
    )
    # a page's app process, started by --web: it ends with the server, even a SIGKILLed one
    p.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)
    p.set_defaults(_monitor_parser=p)


def _child_argv(args: argparse.Namespace) -> list[str]:
    """The monitor's own options again, without the --web ones (for the browser's app)."""
    argv = []
    for action in args._monitor_parser._actions:
        if not action.option_strings or action.dest in _WEB_ONLY or action.dest == "help":
            continue
        value = getattr(args, action.dest, None)
        if value is None or value is False or value == action.default:
            continue
        flag = action.option_strings[-1]
        if value is True:
            argv.append(flag)
        elif isinstance(value, list):
            argv += [flag, *map(str, value)]
        else:
            argv += [flag, str(value)]
    return argv


def stop_children(timeout_s: float = CHILD_STOP_S) -> int:
    """Terminate every process this one started (the open pages' app processes, each
    having replaced its shell), SIGKILL any still there after ``timeout_s``; how many."""
    import psutil

    children = psutil.Process().children(recursive=True)
    for child in children:
        with contextlib.suppress(psutil.NoSuchProcess):
            child.terminate()
    _gone, alive = psutil.wait_procs(children, timeout=timeout_s)
    for child in alive:
        with contextlib.suppress(psutil.NoSuchProcess):
            child.kill()
    return len(children)


def _serve(args: argparse.Namespace) -> int:
    try:
        from fpev_can.monitor.web import PageServer, served_names
    except ImportError as exc:
        raise FpevError("--web needs textual-serve: pip install 'fpev-can[monitor]'") from exc

    class _Server(PageServer):
        """The page server that ends its app processes on SIGTERM and SIGINT.

        textual-serve's own handler only asks aiohttp to shut down, which then waits for
        each open page's app to quit; an app that does not (or a server killed while it
        waits) leaves them orphaned, each spinning on its closed pipes.
        """

        def request_exit(self) -> None:
            stopped = stop_children()
            log.info("stopping: ended %d child process(es) of the open pages", stopped)
            super().request_exit()

    if args.max_pages < 1:
        raise FpevError(f"--max-pages {args.max_pages}: must be at least 1")
    # textual-serve runs the command through the shell, once per browser connection;
    # `exec`: the app replaces the shell, so its parent is this server, which it dies with
    app = [sys.executable, "-m", "fpev_can", "monitor", *_child_argv(args)]
    command = "exec " + shlex.join([*app, "--parent-pid", str(os.getpid())])
    served_names(args.host)  # an address of this machine, else exit 2
    if not ipaddress.ip_address(socket.gethostbyname(args.host)).is_loopback:
        log.warning(
            "--host %s: the dashboard is served beyond this machine, without a login", args.host
        )
    print(f"fpev-can monitor: serving on http://{args.host}:{args.port}", flush=True)
    _Server(command, args.host, args.port, max_pages=args.max_pages).serve()
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        from fpev_can.monitor.app import MonitorApp
    except ImportError as exc:
        raise FpevError(
            f"fpev-can monitor needs Textual ({exc.name} is missing): "
            "pip install 'fpev-can[monitor]'"
        ) from exc
    from fpev_can.monitor.model import MonitorModel
    from fpev_can.monitor.output import run_json, run_snapshot
    from fpev_can.monitor.sources import BusListener, LogPlayer
    from fpev_can.nodes.setup import bus_factory, bus_settings, load_setup

    if args.snapshot_svg and args.snapshot_after is None:
        raise FpevError("--snapshot-svg needs --snapshot-after S")
    if args.parent_pid is not None:
        from fpev_can.executors import die_with_parent

        die_with_parent(args.parent_pid)
    setup = load_setup(args.config, vehicle=args.vehicle, dbc=args.dbc)
    cfg = setup.cfg
    if args.web:
        if args.log is not None:
            LogPlayer.from_file(args.log)  # a bad log fails here, not in the browser
        return _serve(args)
    bitrate, data_bitrate = args.bitrate, args.data_bitrate
    if args.log is not None:
        source: LogPlayer | BusListener = LogPlayer.from_file(args.log, args.speed)
    else:
        settings = bus_settings(cfg, bus_options(args))
        bitrate, data_bitrate = settings.get("bitrate"), settings.get("data_bitrate")
        # No frame IDs (python-can: an empty filter list passes every frame): the monitor
        # counts every frame on the bus for its load figure.
        bus = bus_factory(cfg, [], settings=settings)()
        source = BusListener(bus, f"{settings['interface']} {settings.get('channel') or ''}")

    def model() -> MonitorModel:
        # the bitrate the load is measured against: given, else the config's, else the
        # one dbc-report assumes (classic CAN's 1 Mbit/s)
        return MonitorModel(
            setup,
            int(bitrate or cfg.bus.bitrate or DEFAULT_BITRATE),
            data_bitrate=data_bitrate or cfg.bus.data_bitrate,
        )

    try:
        if args.json:
            return run_json(source, model(), sys.stdout, duration_s=args.duration)
        app = MonitorApp(source, model, duration_s=args.duration)
        if args.snapshot_after is not None:
            return run_snapshot(app, args.snapshot_after, sys.stdout, args.snapshot_svg)
        app.run()
        return 0
    finally:
        if isinstance(source, BusListener):
            source.close()
