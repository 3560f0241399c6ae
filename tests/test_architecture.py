"""What docs/architecture.md claims beyond the import contracts (those are `lint-imports`'):
small modules, commands nobody imports, one registry that knows every method, and docs that
stand alone."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "cgisnet"
MAX_LINES = 300
CLI_HELPERS = {"cgisnet.cli.options", "cgisnet.cli.training", "cgisnet.cli.pipeline_options"}


def modules() -> dict[str, Path]:
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        parts = path.relative_to(SRC.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def imported(path: Path) -> set[str]:
    """Every cgisnet module `path` imports, at any depth (lazy imports included)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cgisnet"):
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names if a.name.startswith("cgisnet"))
    return names


def test_no_module_is_over_300_lines():
    long = {
        name: n
        for name, path in modules().items()
        if (n := len(path.read_text().splitlines())) > MAX_LINES
    }
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_no_library_module_imports_a_command_and_commands_import_no_other_command():
    mods = modules()
    commands = {m for m in mods if m.startswith("cgisnet.cli.") and m not in CLI_HELPERS}
    for name, path in mods.items():
        found = imported(path) & commands
        if name.startswith("cgisnet.cli"):
            assert not found, f"{name} imports the command module(s) {sorted(found)}"
        else:
            cli = {m for m in imported(path) if m == "cgisnet.cli" or m.startswith("cgisnet.cli.")}
            if name != "cgisnet.__main__":
                assert not cli, f"library module {name} imports {sorted(cli)}"


def test_every_command_module_is_in_the_command_table():
    from cgisnet.cli import COMMANDS

    listed = {module for module, _ in COMMANDS.values()}
    commands = {m for m in modules() if m.startswith("cgisnet.cli.") and m not in CLI_HELPERS}
    assert listed == commands


def test_the_registry_knows_every_method_and_each_method_is_complete():
    from cgisnet.methods.method import Method
    from cgisnet.methods.registry import METHODS, POINT_METHODS, UNTRAINED

    method_modules = {
        m for m in modules() if m.startswith("cgisnet.methods.") and m.count(".") == 2
    } - {
        "cgisnet.methods.method",
        "cgisnet.methods.registry",
        "cgisnet.methods.evaluation",
        "cgisnet.methods.rerank_evaluation",  # beside evaluation: the same, re-ranked
        "cgisnet.methods.rerank_metrics",
        "cgisnet.methods.normalise",
        "cgisnet.methods.point",  # shared by the point baselines
    }
    assert {f"cgisnet.methods.{name}" for name in METHODS} == method_modules
    assert set(UNTRAINED) == {"random", "histogram"}
    assert set(POINT_METHODS) <= set(METHODS)
    for name, method in METHODS.items():
        assert isinstance(method, Method) and method.name == name
        if method.describer is not None:
            assert not method.kinds and method.train is None
            continue
        assert method.kinds and (method.load is not None or method.load_file is not None)
        assert method.train is not None and method.config_cls is not None
        assert method.default_preset in method.presets
        for preset in method.presets.values():
            assert isinstance(preset, method.config_cls)
            assert method.reads(preset) in ("clouds", "images", "points4096", "points8192")


def test_table_one_rows_come_from_the_registry_in_its_order():
    from cgisnet.report.table import REFERENCE_ROWS

    keys = [row.key for row in REFERENCE_ROWS]
    assert keys[:3] == ["sift_bow", "netvlad", "netvlad_triplet"]
    assert keys[-5:][0] == "cgisnet" and len(keys) == 11


FORBIDDEN_CITATIONS = re.compile(r"\bSPEC\b|BASELINES\.md|DESIGN\.md|\.\./shared")
MACHINE_PATH = re.compile(r"(?<![\w.])/(?:work|tmp|root|home|Users)/")


def docs_and_sources() -> list[Path]:
    return [
        *sorted(SRC.rglob("*.py")),
        *sorted((ROOT / "docs").glob("*.md")),
        ROOT / "README.md",
    ]


@pytest.mark.parametrize("path", docs_and_sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_docs_and_code_stand_alone(path):
    """Nothing cites files a user of the repository does not have, and no absolute path of a
    particular machine appears in the docs (system paths such as /proc aside)."""
    text = path.read_text()
    cited = FORBIDDEN_CITATIONS.findall(text)
    assert not cited, f"{path.name} cites {sorted(set(cited))}"
    if path.suffix == ".md":
        paths = MACHINE_PATH.findall(text)
        assert not paths, f"{path.name} names machine paths {paths}"
