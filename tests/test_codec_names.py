"""Names from a database file never become code (issue 12 item 2).

``cantools.load_file`` picks the format by suffix; KCD, SYM and ARXML names can hold any
text. Each test writes a small file in one format whose message and signal names would
create a file if they were pasted into code, builds the codec, and checks that nothing
ran and that decode and encode still equal cantools. The codec generates no code at all:
:func:`test_the_codec_compiles_and_evaluates_nothing` checks its modules for it.
"""

from __future__ import annotations

import html
from pathlib import Path

import cantools
import pytest

from fpev_can.canbus import Codec

#: Valid Python identifiers that a code generator would use for its own variables (the
#: codec generated code until issue 21): harmless text, but pasted into source they would
#: shadow its variables. A DBC name can only be of this kind.
COLLIDING = ["data", "values", "round", "r0", "b1", "_P", "counter", "_factory"]


def payloads(tmp_path: Path) -> list[str]:
    """Names that run code (touch a file beside the test) if evaluated, in any position."""
    flag = tmp_path / "PWNED"
    call = f"__import__('pathlib').Path({str(flag)!r}).touch()"
    return [
        f"x if {call} else round",  # an expression inside a call
        f"a\n{call}\n",  # a statement on its own line
        f"q'); {call} #",  # closing a string
        f"_s0 = 1; {call}",
    ]


def assert_inert(codec: Codec, db, names: list[str], tmp_path: Path) -> None:
    """Built, decode and encode equal cantools, nothing ran."""
    assert len(codec) == len(db.messages) and not codec.skipped
    for message in db.messages:
        mc = codec[message.name]
        assert [s.name for s in message.signals] == list(mc.signal_names)
        for data in (
            bytes(message.length),
            bytes(range(1, message.length + 1)),
            b"\xff" * message.length,
        ):
            theirs = message.decode(data, decode_choices=False, scaling=True)
            assert mc.decode_dict(data) == theirs
            ours = mc.encode([theirs[n] for n in mc.signal_names])
            assert not (tmp_path / "PWNED").exists(), "a name from the file ran as code"
            assert ours == message.encode(theirs, scaling=True, strict=False)
    assert names  # each test passes the names its file holds


def test_the_codec_compiles_and_evaluates_nothing():
    """The codec's modules call none of exec, eval, compile (or import them by name)."""
    import ast

    import fpev_can.canbus

    package = Path(fpev_can.canbus.__file__).parent
    for module in (package / "codec.py", package / "frame_table.py"):  # sources, if compiled
        tree = ast.parse(module.read_text())
        called = {
            node.func.id
            for node in ast.walk(tree)
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
        }
        named = {node.id for node in ast.walk(tree) if isinstance(node, ast.Name)}
        assert not {"exec", "eval", "compile", "__import__"} & (called | named), module


def test_dbc_names_that_collide_with_generated_variables(tmp_path):
    sigs = "\n".join(
        f" SG_ {name} : {8 * i}|8@1{'-' if i % 2 else '+'} ({2 if i % 3 else 0.5},{i}) "
        f'[-1000|1000] "" X'
        for i, name in enumerate(COLLIDING)
    )
    path = tmp_path / "names.dbc"
    path.write_text(
        f'VERSION ""\n\nBS_:\n\nBU_: X\n\nBO_ 16 round: 8 X\n{sigs}\n'
        'BO_ 17 data: 2 X\n SG_ values : 7|12@0+ (3,-5) [0|0] "" X\n'
    )
    codec = Codec.from_dbc(path)
    assert_inert(codec, codec.db, [*COLLIDING, "round", "data", "values"], tmp_path)


def xml_attr(text: str) -> str:
    """Text as an XML attribute value, newlines kept (a parser turns a raw one to a space)."""
    return html.escape(text).replace("\n", "&#10;")


def kcd_text(names: list[str]) -> str:
    signals = "\n".join(
        f'<Signal name="{xml_attr(n)}" offset="{16 * i}" length="12">'
        f'<Value type="{"signed" if i % 2 else "unsigned"}" slope="{0.25 if i % 2 else 2}" '
        f'intercept="{i + 1}"/></Signal>'
        for i, n in enumerate(names)
    )
    return (
        '<NetworkDefinition xmlns="http://kayak.2codeornot2code.org/1.0">\n'
        '<Bus name="b">\n'
        f'<Message id="0x010" name="{xml_attr(names[0])}" length="8">\n{signals}\n'
        "</Message>\n</Bus>\n</NetworkDefinition>\n"
    )


@pytest.mark.parametrize("which", ["all", 0, 1, 2, 3])
def test_kcd_names_do_not_run(tmp_path, which):
    names = payloads(tmp_path) if which == "all" else payloads(tmp_path)[which : which + 1]
    path = tmp_path / "hostile.kcd"
    path.write_text(kcd_text(names))
    codec = Codec.from_dbc(path)
    assert codec.db.messages[0].signals[0].name == names[0]  # cantools kept the text
    assert_inert(codec, codec.db, names, tmp_path)


def test_sym_names_do_not_run(tmp_path):
    # a SYM name may hold anything but whitespace and = ( ] -
    names = ["x);raise;#", "__import__;'\"", "a)if[1", "q'''+b0", "_s0;_lo1"]
    lines = [
        f"Var={n} {'signed' if i % 2 else 'unsigned'} {12 * i},12 /f:{2 if i % 2 else 0.5} /o:{i}"
        for i, n in enumerate(names)
    ]
    text = (
        'FormatVersion=6.0 // Do not edit this line!\nTitle="t"\n\n{SENDRECEIVE}\n\n'
        f"[{names[0]}]\nID=010h\nLen=8\n" + "\n".join(lines) + "\n"
    )
    path = tmp_path / "hostile.sym"
    path.write_text(text)
    codec = Codec.from_dbc(path)
    assert [s.name for s in codec.db.messages[0].signals] == names
    assert_inert(codec, codec.db, names, tmp_path)


ARXML = """<?xml version="1.0" encoding="UTF-8"?>
<AUTOSAR xmlns="http://autosar.org/schema/r4.0"><AR-PACKAGES>
 <AR-PACKAGE><SHORT-NAME>Cluster</SHORT-NAME><ELEMENTS><CAN-CLUSTER><SHORT-NAME>C</SHORT-NAME>
  <CAN-CLUSTER-VARIANTS><CAN-CLUSTER-CONDITIONAL><BAUDRATE>500000</BAUDRATE><PHYSICAL-CHANNELS>
  <CAN-PHYSICAL-CHANNEL><SHORT-NAME>CH</SHORT-NAME><FRAME-TRIGGERINGS><CAN-FRAME-TRIGGERING>
   <SHORT-NAME>FT</SHORT-NAME><FRAME-REF DEST="CAN-FRAME">/Frame/{frame}</FRAME-REF>
   <CAN-ADDRESSING-MODE>STANDARD</CAN-ADDRESSING-MODE><IDENTIFIER>16</IDENTIFIER>
  </CAN-FRAME-TRIGGERING></FRAME-TRIGGERINGS></CAN-PHYSICAL-CHANNEL></PHYSICAL-CHANNELS>
  </CAN-CLUSTER-CONDITIONAL></CAN-CLUSTER-VARIANTS></CAN-CLUSTER></ELEMENTS></AR-PACKAGE>
 <AR-PACKAGE><SHORT-NAME>Frame</SHORT-NAME><ELEMENTS><CAN-FRAME><SHORT-NAME>{frame}</SHORT-NAME>
  <FRAME-LENGTH>8</FRAME-LENGTH><PDU-TO-FRAME-MAPPINGS><PDU-TO-FRAME-MAPPING><SHORT-NAME>PF</SHORT-NAME>
  <PACKING-BYTE-ORDER>MOST-SIGNIFICANT-BYTE-LAST</PACKING-BYTE-ORDER>
  <PDU-REF DEST="I-SIGNAL-I-PDU">/PDU/P</PDU-REF><START-POSITION>0</START-POSITION>
 </PDU-TO-FRAME-MAPPING></PDU-TO-FRAME-MAPPINGS></CAN-FRAME></ELEMENTS></AR-PACKAGE>
 <AR-PACKAGE><SHORT-NAME>PDU</SHORT-NAME><ELEMENTS><I-SIGNAL-I-PDU><SHORT-NAME>P</SHORT-NAME>
  <LENGTH>8</LENGTH><I-SIGNAL-TO-PDU-MAPPINGS>{mappings}</I-SIGNAL-TO-PDU-MAPPINGS>
 </I-SIGNAL-I-PDU></ELEMENTS></AR-PACKAGE>
 <AR-PACKAGE><SHORT-NAME>ISignal</SHORT-NAME><ELEMENTS>{isignals}</ELEMENTS></AR-PACKAGE>
 <AR-PACKAGE><SHORT-NAME>Signal</SHORT-NAME><ELEMENTS>{systemsignals}</ELEMENTS></AR-PACKAGE>
 <AR-PACKAGE><SHORT-NAME>CM</SHORT-NAME><ELEMENTS>{compu}</ELEMENTS></AR-PACKAGE>
</AR-PACKAGES></AUTOSAR>
"""


def arxml_text(names: list[str]) -> str:
    maps, isig, ssig, compu = [], [], [], []
    for i, name in enumerate(names):
        n = html.escape(name)
        order = "MOST-SIGNIFICANT-BYTE-LAST" if i % 2 == 0 else "MOST-SIGNIFICANT-BYTE-FIRST"
        start = 16 * i if i % 2 == 0 else 16 * i + 7
        maps.append(
            f"<I-SIGNAL-TO-I-PDU-MAPPING><SHORT-NAME>M{i}</SHORT-NAME>"
            f'<I-SIGNAL-REF DEST="I-SIGNAL">/ISignal/{n}</I-SIGNAL-REF>'
            f"<PACKING-BYTE-ORDER>{order}</PACKING-BYTE-ORDER>"
            f"<START-POSITION>{start}</START-POSITION></I-SIGNAL-TO-I-PDU-MAPPING>"
        )
        isig.append(
            f"<I-SIGNAL><SHORT-NAME>{n}</SHORT-NAME><LENGTH>12</LENGTH>"
            f'<SYSTEM-SIGNAL-REF DEST="SYSTEM-SIGNAL">/Signal/S{i}</SYSTEM-SIGNAL-REF>'
            "</I-SIGNAL>"
        )
        ssig.append(
            f"<SYSTEM-SIGNAL><SHORT-NAME>S{i}</SHORT-NAME><PHYSICAL-PROPS>"
            "<SW-DATA-DEF-PROPS-VARIANTS><SW-DATA-DEF-PROPS-CONDITIONAL>"
            f'<COMPU-METHOD-REF DEST="COMPU-METHOD">/CM/L{i}</COMPU-METHOD-REF>'
            "</SW-DATA-DEF-PROPS-CONDITIONAL></SW-DATA-DEF-PROPS-VARIANTS>"
            "</PHYSICAL-PROPS></SYSTEM-SIGNAL>"
        )
        num, den = (i + 2, 1) if i % 2 == 0 else (1, 4)  # integer scale: cantools' divmod path
        compu.append(
            f"<COMPU-METHOD><SHORT-NAME>L{i}</SHORT-NAME><CATEGORY>LINEAR</CATEGORY>"
            "<COMPU-INTERNAL-TO-PHYS><COMPU-SCALES><COMPU-SCALE><COMPU-RATIONAL-COEFFS>"
            f"<COMPU-NUMERATOR><V>{i + 1}</V><V>{num}</V></COMPU-NUMERATOR>"
            f"<COMPU-DENOMINATOR><V>{den}</V></COMPU-DENOMINATOR>"
            "</COMPU-RATIONAL-COEFFS></COMPU-SCALE></COMPU-SCALES>"
            "</COMPU-INTERNAL-TO-PHYS></COMPU-METHOD>"
        )
    return ARXML.format(
        frame=html.escape(names[0]),
        mappings="".join(maps),
        isignals="".join(isig),
        systemsignals="".join(ssig),
        compu="".join(compu),
    )


@pytest.mark.parametrize("which", ["all", 0, 1, 2, 3])
def test_arxml_names_do_not_run(tmp_path, which):
    names = payloads(tmp_path) if which == "all" else payloads(tmp_path)[which : which + 1]
    path = tmp_path / "hostile.arxml"
    path.write_text(arxml_text(names))
    codec = Codec.from_dbc(path)
    message = codec.db.messages[0]
    assert sorted(s.name for s in message.signals) == sorted(names)
    if len(names) > 1:
        assert {s.byte_order for s in message.signals} == {"little_endian", "big_endian"}
    assert_inert(codec, codec.db, names, tmp_path)


@pytest.mark.parametrize("fmt", ["kcd", "arxml"])
def test_hostile_database_replays_through_the_cli_without_running(tmp_path, fmt):
    """The path the review used: a crafted database given to ``--dbc``."""
    from fpev_can.cli import main

    names = payloads(tmp_path)
    path = tmp_path / f"hostile.{fmt}"
    path.write_text(kcd_text(names) if fmt == "kcd" else arxml_text(names))
    log = tmp_path / "x.log"
    log.write_text("(0.000000) vcan0 010#0102030405060708\n")
    code = main(
        ["replay", str(log), "--dbc", str(path), "--out", str(tmp_path / "o"), "--no-progress"]
    )
    assert code == 2  # not the FPEV4 protocol: refused at start-up, and nothing ran
    assert not (tmp_path / "PWNED").exists()
    assert cantools.database.load_file(str(path)).messages  # cantools read the file
