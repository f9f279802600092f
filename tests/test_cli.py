"""fpev-can's subcommand discovery: one module per subcommand, shared helpers apart."""

import argparse

import pytest

from fpev_can.cli import build_parser, main


def _subcommands(parser: argparse.ArgumentParser) -> set[str]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def test_helpers_module_is_not_a_subcommand():
    names = _subcommands(build_parser())
    assert {"run", "sim", "demo", "replay", "paper", "sweep", "bench", "dbc-report"} <= names
    assert not any(n.startswith("_") for n in names)


def test_helpers_usage_error_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["_helpers"])
    assert exc.value.code == 2 and "invalid choice: '_helpers'" in capsys.readouterr().err
