"""`fpev-can config show/reference`, docs/config.md, and one copy of each packaged file."""

import ast
from pathlib import Path

import yaml

from fpev_can.cli import main
from fpev_can.config import PACKAGE_DATA, Config, config_from_dict, load_config, to_dict
from fpev_can.config_reference import BOTH, reference, reference_markdown
from test_layout import import_graph, module_name, package_modules, relative

REPO = Path(__file__).resolve().parents[1]


def _leaf_keys(data: dict, prefix: str = "") -> set[str]:
    """Dotted keys of a config dict; list items as ``key[].x``, surfaces as ``.<name>.``."""
    keys = set()
    for name, value in data.items():
        key = f"{prefix}{name}"
        if isinstance(value, dict) and name != "surfaces":
            keys |= _leaf_keys(value, f"{key}.")
            continue
        keys.add(key)
        if name == "surfaces":
            keys |= _leaf_keys(next(iter(value.values())), f"{key}.<name>.")
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            keys |= _leaf_keys(value[0], f"{key}[].")
    return keys


def test_reference_covers_every_key_with_a_meaning_and_its_users():
    rows = reference()
    assert {r.key for r in rows} == _leaf_keys(to_dict(Config()))
    for r in rows:
        assert r.doc and r.type and r.users and set(r.users) <= set(BOTH), r
    by_key = {r.key: r for r in rows}
    assert (
        by_key["vehicle.mass_kg"].unit == "kg" and by_key["vehicle.mass_kg"].range == "(0, 10000]"
    )
    assert by_key["bus.interface"].users == ("run", "sim", "monitor")
    assert by_key["estimator.discretization"].type == "'backward_euler' | 'tustin'"


def _readers() -> dict[str, set[str]]:
    """Each attribute name read anywhere in the package outside the configuration's own
    modules, and the modules that read it."""
    readers: dict[str, set[str]] = {}
    for path in package_modules():
        if relative(path) in ("config.py", "config_reference.py"):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Attribute):
                readers.setdefault(node.attr, set()).add(module_name(path))
    # a configuration property (corner_mass_kg) reads the fields it is computed from
    derived = _config_properties()
    changed = True
    while changed:
        changed = False
        for prop, fields in derived.items():
            for f in fields:
                before = len(readers.setdefault(f, set()))
                readers[f] |= readers.get(prop, set())
                changed |= len(readers[f]) != before
    return readers


def _config_properties() -> dict[str, set[str]]:
    """Each property of the configuration's dataclasses and the attributes it reads."""
    tree = ast.parse((REPO / "fpev_can" / "config.py").read_text(encoding="utf-8"))
    return {
        fn.name: {n.attr for n in ast.walk(fn) if isinstance(n, ast.Attribute)}
        for cls in tree.body
        if isinstance(cls, ast.ClassDef)
        for fn in cls.body
        if isinstance(fn, ast.FunctionDef)
        and any(getattr(d, "id", "") == "property" for d in fn.decorator_list)
    }


def _field(key: str) -> str:
    """The dataclass field a reference key names (``scenario.road[].surface``: surface)."""
    return key.split("[")[0].split(".<")[0].rsplit(".", 1)[-1]


def test_every_key_is_read_by_the_code():
    readers = _readers()
    unread = [r.key for r in reference() if _field(r.key) not in readers]
    assert not unread, f"configuration keys nothing reads (remove them, or use them): {unread}"


def test_every_command_a_key_lists_can_reach_code_that_reads_it():
    """ "used by" may not name a command none of whose code (its module and all it imports)
    reads the key."""
    graph, readers = import_graph(), _readers()

    def reach(module: str) -> set[str]:
        seen, todo = set(), [module]
        while todo:
            if (m := todo.pop()) not in seen:
                seen.add(m)
                todo.extend(graph.get(m, ()))
        return seen

    code = {c: reach(f"fpev_can.commands.{c}") for c in BOTH}
    wrong = {
        r.key: [c for c in r.users if not code[c] & readers.get(_field(r.key), set())]
        for r in reference()
    }
    wrong = {key: commands for key, commands in wrong.items() if commands}
    assert not wrong, f"keys listing commands that cannot read them: {wrong}"


def test_docs_config_md_is_the_generated_reference(capsys):
    assert main(["-q", "config", "reference"]) == 0
    printed = capsys.readouterr().out
    assert printed == reference_markdown()
    assert (REPO / "docs" / "config.md").read_text() == printed, (
        "docs/config.md is stale: fpev-can config reference > docs/config.md"
    )


def test_config_show_prints_every_key_and_reads_back(capsys):
    path = REPO / "configs" / "paper_sim.yaml"
    assert main(["-q", "config", "show", "--config", str(path)]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert _leaf_keys(shown) == _leaf_keys(to_dict(Config()))
    assert config_from_dict(shown, "shown") == load_config(path)
    assert main(["-q", "config", "show"]) == 0
    assert config_from_dict(yaml.safe_load(capsys.readouterr().out)) == load_config()


def test_one_copy_of_each_packaged_file():
    for top, packaged in (
        ("dbc/fpev4.dbc", "fpev4.dbc"),
        ("configs/fpev4_sawyer.yaml", "fpev4_sawyer.yaml"),
        ("configs/paper_sim.yaml", "paper_sim.yaml"),
        ("configs/braking.yaml", "braking.yaml"),
    ):
        assert (REPO / top).resolve() == (PACKAGE_DATA / packaged).resolve(), top
        assert not (PACKAGE_DATA / packaged).is_symlink()  # the real file is packaged


def test_config_show_with_a_vehicle_prints_the_profile_too(capsys):
    """Two YAML documents: the configuration, then every key of the vehicle profile after
    its defaults (here the renamed bus, which leaves out most optional keys)."""
    import dataclasses

    from fpev_can.vehicles.profile import Binding, VehicleProfile, load_profile, profile_from_dict

    path = REPO / "tests" / "data" / "fpev4_renamed.yaml"
    assert main(["-q", "config", "show", "--vehicle", str(path)]) == 0
    out = capsys.readouterr().out
    cfg, profile = yaml.safe_load_all(out)
    assert config_from_dict(cfg) == load_config()
    assert profile_from_dict(profile, "shown") == load_profile(path)
    assert list(profile) == [f.name for f in dataclasses.fields(VehicleProfile)]
    given = yaml.safe_load(path.read_text())
    assert "integrity" in given and "messages" not in given and "accel_y" in given["inputs"]
    assert profile["messages"] == {} and profile["dbc_strict"] is True  # defaults shown
    assert profile["inputs"]["reference_speed"] is None
    assert list(profile["inputs"]["accel_x"]) == [f.name for f in dataclasses.fields(Binding)]
    assert profile["inputs"]["accel_x"]["scale"] == -1.0
    assert "(DBC: " in out and "fpev4_renamed.dbc" in out
    assert main(["-q", "config", "show"]) == 0
    assert "---" not in capsys.readouterr().out  # without --vehicle: the configuration only
