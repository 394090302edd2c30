"""The package's imports point one way, down its layers (design.md §4).

maths → hands → loop → studies and campaigns → reports → cli, with the domain data
(``objects``) and the errors under everything. A module may import its own layer and
the layers below it, never one above. Every import counts, also those inside functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "graspilc"

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundation", ("graspilc", "errors", "objects", "seeds", "atomicfile", "readfile", "closing")),
    (
        "maths",
        (
            "lti",
            "sysid",
            "youla",
            "ilc",
            "convergence",
            "divergence",
            "tuning",
            "reidentify",
            "paper",
            "carryover",
        ),
    ),
    ("hands", ("hands", "hands.*")),
    ("loop", ("loop", "calibrate", "deadband")),
    (
        "studies and campaigns",
        (
            "studies",
            "progress",
            "planning",
            "learning_run",
            "scheduler",
            "campaign",
            "config",
            "parallel",
            "store",
            "store.*",
            "tolerance",
            "floor",
            "library",
        ),
    ),
    (
        "reports",
        (
            "report",
            "report.*",
            "export",
            "live",
            "view",
        ),
    ),
    ("cli", ("cli", "cli.*", "__main__")),
)
"""Each layer and its modules (relative to ``graspilc``; ``hands.*`` is every backend)."""

HANDS_MAY_USE = {"graspilc.lti"}
"""What the hands may import of the maths: transfer functions to step, no design."""


def module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> int:
    """Index in :data:`LAYERS` of a ``graspilc`` module."""
    rel = module.removeprefix("graspilc").removeprefix(".") or "graspilc"
    for i, (_, members) in enumerate(LAYERS):
        for m in members:
            if rel == m or (m.endswith(".*") and rel.startswith(m[:-1])):
                return i
    raise AssertionError(
        f"module {module} is in no layer: add it to LAYERS in tests/test_layers.py, in the "
        "lowest layer whose modules it needs"
    )


def root_exports() -> dict[str, str]:
    """The lazy export table of ``graspilc/__init__.py`` (name -> module)."""
    tree = ast.parse((SRC / "__init__.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", "") == "_EXPORTS":
            return ast.literal_eval(node.value)  # type: ignore[arg-type]
    raise AssertionError("graspilc/__init__.py: expected an _EXPORTS table, found none")


def imports(path: Path, exports: dict[str, str]) -> list[tuple[int, str]]:
    """Line and ``graspilc`` module of every import in a file, lazy ones included."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("graspilc")]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("graspilc"):
            base = str(node.module)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                sub_path = SRC.parent / Path(*sub.split("."))
                if sub_path.with_suffix(".py").exists() or (sub_path / "__init__.py").exists():
                    found.append((node.lineno, sub))
                elif base == "graspilc" and alias.name in exports:
                    found.append((node.lineno, exports[alias.name]))
                else:
                    found.append((node.lineno, base))
    return found


def violations(
    files: dict[str, list[tuple[int, str]]],
) -> list[str]:
    """Every import of a higher layer, and every design the hands import."""
    out = []
    for module, found in sorted(files.items()):
        own = layer_of(module)
        for line, target in sorted(set(found)):
            theirs = layer_of(target)
            if theirs > own:
                out.append(
                    f"{module}:{line} imports {target}: {LAYERS[own][0]} (layer {own}) may not "
                    f"import {LAYERS[theirs][0]} (layer {theirs})"
                )
            elif own == 2 and theirs == 1 and target not in HANDS_MAY_USE:
                out.append(
                    f"{module}:{line} imports {target}: the hands may use only "
                    f"{sorted(HANDS_MAY_USE)} of the maths (they know nothing of designs)"
                )
    return out


def package_imports() -> dict[str, list[tuple[int, str]]]:
    exports = root_exports()
    return {module_name(p): imports(p, exports) for p in sorted(SRC.rglob("*.py"))}


def test_imports_point_down_the_layers():
    found = violations(package_imports())
    assert not found, "imports that point up the layers:\n" + "\n".join(found)


def test_every_module_has_a_layer():
    for module in package_imports():
        layer_of(module)


def test_the_check_sees_an_upward_import_and_a_design_in_a_hand():
    upward = {"graspilc.hands.lti": [(7, "graspilc.loop")], "graspilc.loop": []}
    assert violations(upward) == [
        "graspilc.hands.lti:7 imports graspilc.loop: hands (layer 2) may not import loop (layer 3)"
    ]
    design = {"graspilc.hands.mujoco": [(3, "graspilc.sysid"), (4, "graspilc.lti")]}
    assert len(violations(design)) == 1 and "sysid" in violations(design)[0]
    with pytest.raises(AssertionError, match="in no layer"):
        violations({"graspilc.newthing": []})


def test_names_imported_from_the_package_resolve_to_their_module(tmp_path):
    exports = root_exports()
    path = tmp_path / "m.py"
    path.write_text(
        "from graspilc import __version__, youla\n"
        "def f():\n"
        "    from graspilc import run_trial\n"
        "    from graspilc.hands import protocol as p\n"
    )
    assert imports(path, exports) == [
        (1, "graspilc"),
        (1, "graspilc.youla"),
        (3, "graspilc.loop"),
        (4, "graspilc.hands.protocol"),
    ]
