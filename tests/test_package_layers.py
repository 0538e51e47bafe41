"""The package graph of ``meshedup``: phases import only phases below them, and no module cycle.

The layers read like the pipeline: ``core`` (config, errors, store) and ``io`` (file formats) at
the bottom, then rendering, the synthetic sensors, reconstruction, targets, depth-image metrics
and fillers, learning, evaluation, the report and the command-line apps at the top. Every import
(module level or lazy) is found statically with the same walker as the dvc.yaml deps test.
"""

from __future__ import annotations

import ast
from pathlib import Path

from test_dvc_deps import ROOT, _imported_names, module_file

LAYERS = ["core", "io", "render", "synth", "recon", "targets", "depth", "learn", "eval", "report",
          "apps"]
PKG = ROOT / "meshedup"


def _modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _edges() -> dict[str, set[str]]:
    mods = _modules()
    edges: dict[str, set[str]] = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        names = _imported_names(tree, name, path.name == "__init__.py")
        edges[name] = {n for n in names if n in mods and n != name}
    return edges


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def test_top_level_holds_only_the_layer_packages() -> None:
    pkgs = sorted(p.name for p in PKG.iterdir() if (p / "__init__.py").is_file())
    mods = sorted(p.name for p in PKG.glob("*.py") if p.name != "__init__.py")
    assert pkgs == sorted(LAYERS), pkgs
    assert mods == [], f"meshedup/ should hold packages only, found modules {mods}"


def test_no_import_points_up_the_layers() -> None:
    up = []
    for src, dsts in _edges().items():
        a = _layer(src)
        for dst in dsts:
            b = _layer(dst)
            if a and b and LAYERS.index(b) > LAYERS.index(a):
                up.append(f"{src} -> {dst}")
    assert not up, "imports pointing up the layers:\n  " + "\n  ".join(sorted(up))


def test_no_import_cycle() -> None:
    edges = _edges()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(edges.get(n, ())):
            # a package's __init__ is a parent of its modules, not a dependency cycle
            if n.startswith(m + "."):
                continue
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if not state.get(m):
                cyc = visit(m)
                if cyc:
                    return cyc
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(edges):
        if not state.get(n):
            cyc = visit(n)
            assert cyc is None, "import cycle: " + " -> ".join(cyc)


def test_the_checker_sees_an_upward_import(tmp_path: Path) -> None:
    """The walker finds a lazy import inside a function (so the layer test can fail)."""
    tree = ast.parse("def f():\n    from meshedup.apps import cli\n")
    assert "meshedup.apps.cli" in _imported_names(tree, "meshedup.core.x", False)
    assert module_file(ROOT, "meshedup.apps.cli") is not None
