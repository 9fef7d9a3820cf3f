"""What import-linter cannot say about ``pipeline``: it writes nothing.

The import contracts (pyproject.toml) keep the bus, Zenoh, our MCAP writer
and process pools out of ``pipeline``; this test reads its source for the
ways a module writes without importing anything forbidden: files opened for
writing, ``write_text``/``write_bytes``, ``mkdir``, figures saved, files
moved or removed, and ``mcap``'s writer (the reader is allowed).
"""

from __future__ import annotations

import ast
from pathlib import Path

PIPELINE = Path(__file__).resolve().parent.parent / "pipeline"
WRITING_CALLS = {"write_text", "write_bytes", "mkdir", "makedirs", "savefig", "unlink", "rmtree",
                 "touch", "save", "savez", "savetxt", "tofile"}
OS_ONLY = {"replace", "rename", "remove", "rmdir"}   # str.replace, list.remove are fine


def _writes(tree: ast.AST) -> list[str]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("mcap.writer"):
            out.append(f"line {node.lineno}: imports mcap.writer")
        if isinstance(node, ast.Import) and any(a.name.startswith("mcap.writer")
                                                for a in node.names):
            out.append(f"line {node.lineno}: imports mcap.writer")
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
        if name in WRITING_CALLS or (name in OS_ONLY and isinstance(f, ast.Attribute)
                                     and _is_os(f)):
            out.append(f"line {node.lineno}: {name}()")
        if name == "open":
            mode = node.args[1] if len(node.args) > 1 else next(
                (k.value for k in node.keywords if k.arg == "mode"), None)
            if isinstance(mode, ast.Constant) and set(str(mode.value)) & set("wax+"):
                out.append(f"line {node.lineno}: open(..., {mode.value!r})")
    return out


def _is_os(f: ast.Attribute) -> bool:
    """``os.replace`` moves a file; ``str.replace`` or ``dataclasses.replace`` do not."""
    return isinstance(f.value, ast.Name) and f.value.id in ("os", "shutil")


def test_pipeline_writes_nothing():
    found = {str(p.relative_to(PIPELINE.parent)): w for p in sorted(PIPELINE.rglob("*.py"))
             if (w := _writes(ast.parse(p.read_text(encoding="utf-8"))))}
    assert found == {}


def test_the_check_sees_a_write():
    src = "import os\nopen('x', 'w')\nPath('y').write_text('z')\nos.replace('a', 'b')\n" \
          "from mcap.writer import Writer\n"
    assert len(_writes(ast.parse(src))) == 4


def _root_packages(top: Path) -> set[str]:
    return {p.parent.name for p in top.glob("*/__init__.py")}


def _layered(config: dict) -> tuple[set[str], set[str]]:
    """The root packages import-linter is told of, and those the top-level layers
    contract places."""
    lint = config["tool"]["importlinter"]
    top = next(c for c in lint["contracts"] if c["type"] == "layers" and not c.get("containers"))
    placed = {name.strip() for layer in top["layers"] for name in layer.split("|")}
    return set(lint["root_packages"]), placed


def test_every_root_package_is_in_a_layer():
    """import-linter's ``exhaustive`` needs a container, so the root layers' own
    exhaustiveness is checked here: a new top-level package must be given its place."""
    import tomllib

    top = PIPELINE.parent
    config = tomllib.loads((top / "pyproject.toml").read_text(encoding="utf-8"))
    roots, placed = _layered(config)
    assert roots == _root_packages(top)
    assert placed == roots - {"tests"}
    installed = {pattern.rstrip("*") for pattern in
                 config["tool"]["setuptools"]["packages"]["find"]["include"]}
    assert installed == roots - {"tests"}
    assert set(config["tool"]["mypy"]["packages"]) == roots - {"tests"}


def test_the_layer_check_sees_a_package_left_out(tmp_path: Path):
    (tmp_path / "newpkg").mkdir()
    (tmp_path / "newpkg" / "__init__.py").write_text("")
    (tmp_path / "contract").mkdir()
    (tmp_path / "contract" / "__init__.py").write_text("")
    config = {"tool": {"importlinter": {"root_packages": ["contract"], "contracts": [
        {"type": "layers", "layers": ["contract"], "containers": []}]}}}
    roots, _ = _layered(config)
    assert roots != _root_packages(tmp_path)
