"""The guide's examples (docs/api.md) run, in order, and print what the guide shows."""

import contextlib
import importlib.util
import io
import re
from pathlib import Path

import pytest

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "api.md"
BLOCK = re.compile(r"```(python|text)\n(.*?)```", re.DOTALL)


def examples() -> list[tuple[str, str | None]]:
    """Each python block of the guide with the text block right after it (its output)."""
    blocks = BLOCK.findall(GUIDE.read_text())
    out: list[tuple[str, str | None]] = []
    for kind, body in blocks:
        if kind == "python":
            out.append((body, None))
        elif out and out[-1][1] is None:
            out[-1] = (out[-1][0], body)
        else:
            pytest.fail(f"{GUIDE}: a text block must follow a python block, found:\n{body}")
    return out


def test_guide_examples_run_and_print_what_they_show(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = examples()
    assert len(blocks) >= 5, "expected the guide's examples, found fewer python blocks"
    namespace: dict[str, object] = {"__name__": "guide"}
    for i, (code, shown) in enumerate(blocks):
        if "import pandas" in code and importlib.util.find_spec("pandas") is None:
            pytest.skip(
                "pandas is not installed: pip install -e '.[test]' -c constraints.txt "
                "runs this example"
            )
        stdout = io.StringIO()
        with contextlib.redirect_stdout(stdout):
            exec(compile(code, f"{GUIDE.name} example {i + 1}", "exec"), namespace)
        if shown is not None:
            printed = [line.rstrip() for line in stdout.getvalue().splitlines()]
            assert printed == [line.rstrip() for line in shown.splitlines()], (
                f"example {i + 1} of {GUIDE.name} printed something else than the guide shows"
            )


def test_every_public_name_resolves_lazily():
    import subprocess
    import sys

    code = (
        "import sys, graspilc\n"
        "heavy = {'control', 'scipy', 'mujoco', 'matplotlib'} & set(sys.modules)\n"
        "assert not heavy, heavy\n"
        "missing = [n for n in graspilc.__all__ if getattr(graspilc, n, None) is None]\n"
        "assert not missing, missing\n"
        "assert graspilc.youla.design is graspilc.design\n"
        "print(graspilc.__version__)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert re.fullmatch(r"\d+\.\d+\.\d+.*\n", result.stdout)


def test_unknown_name_says_where_to_look():
    import graspilc

    with pytest.raises(AttributeError, match="graspilc.__all__"):
        _ = graspilc.no_such_name  # type: ignore[attr-defined]


def test_every_module_declares_all():
    import ast

    src = GUIDE.parents[1] / "src" / "graspilc"
    for path in sorted(src.rglob("*.py")):
        tree = ast.parse(path.read_text())
        declared = [
            node
            for node in tree.body
            if isinstance(node, ast.Assign | ast.AnnAssign)
            and any(
                isinstance(t, ast.Name) and t.id == "__all__"
                for t in (node.targets if isinstance(node, ast.Assign) else [node.target])
            )
        ]
        assert declared, f"{path.relative_to(src)}: expected an __all__, found none"
    import graspilc

    for name in graspilc.__all__:
        assert hasattr(graspilc, name), name
