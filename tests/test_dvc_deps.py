"""Every stage in dvc.yaml depends on all project code it imports.

For each stage, the module of its ``cmd`` (``python -m pipeline.<x>``) is walked statically: every
``import`` and ``from ... import`` of a project module (``meshedup.*``, ``pipeline.*``), at module
level or lazily inside a function, is followed transitively, with the ``__init__.py`` of every
package on the way (Python executes them). Imports under ``if TYPE_CHECKING:`` never run and are
not followed. Each file reached must be covered by a dep of the stage: the file itself or a
folder holding it. dvc.yaml is read at test time, so new stages and deps are checked as they come.
"""

from __future__ import annotations

import ast
import copy
import functools
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("meshedup", "pipeline")
CMD = re.compile(r"python\s+-m\s+(pipeline(?:\.\w+)+)")


# ----------------------------------------------------------------------------- the checker
def module_file(root: Path, module: str) -> Path | None:
    """The file Python runs for ``module`` under ``root`` (package ``__init__.py`` or ``.py``)."""
    base = root.joinpath(*module.split("."))
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imported_names(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    """Dotted names a module may import when it runs (``from a import b``: ``a`` and ``a.b``)."""
    names: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return names


@functools.lru_cache(maxsize=None)
def import_closure(root: Path, module: str, packages: tuple[str, ...] = PACKAGES) -> frozenset[str]:
    """Project files (posix paths relative to ``root``) that running ``module`` can execute."""
    seen: set[str] = set()
    files: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen or name.split(".")[0] not in packages:
            continue
        seen.add(name)
        parts = name.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))  # parent packages run first
        path = module_file(root, name)
        if path is None:  # ``from pkg import attribute``: not a module of its own
            continue
        files.add(path.relative_to(root).as_posix())
        tree = ast.parse(path.read_text(), filename=str(path))
        todo.extend(_imported_names(tree, name, path.name == "__init__.py"))
    return frozenset(files)


def stage_templates(dvc: dict) -> dict[str, dict]:
    """``{stage: body}``; a ``foreach`` stage's body is its ``do`` template."""
    return {name: (st["do"] if "foreach" in st else st) for name, st in dvc["stages"].items()}


def dep_paths(body: dict) -> list[str]:
    out = []
    for dep in body.get("deps", []):
        out.extend(dep if isinstance(dep, dict) else [dep])  # a dep may carry options
    return [str(d).rstrip("/") for d in out]


def covered(path: str, deps: list[str]) -> bool:
    return any(path == d or path.startswith(d + "/") for d in deps)


def uncovered(dvc: dict, root: Path = ROOT) -> dict[str, list[str]]:
    """``{stage: [imported project files no dep covers]}`` (stages with gaps only)."""
    gaps: dict[str, list[str]] = {}
    for name, body in stage_templates(dvc).items():
        match = CMD.search(body["cmd"])
        assert match, f"dvc.yaml: stage '{name}': cmd is not 'python -m pipeline.<stage> ...'"
        module = match.group(1)
        assert module_file(root, module), f"dvc.yaml: stage '{name}': no module {module}"
        deps = dep_paths(body)
        missing = sorted(f for f in import_closure(root, module) if not covered(f, deps))
        if missing:
            gaps[name] = missing
    return gaps


def load_dvc() -> dict:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())


# ----------------------------------------------------------------------------- the real dvc.yaml
def test_every_stage_depends_on_all_code_it_imports() -> None:
    gaps = uncovered(load_dvc())
    assert not gaps, "dvc.yaml: stages miss deps on code they import:\n" + "\n".join(
        f"  {stage}: {', '.join(files)}" for stage, files in gaps.items())


def test_code_deps_exist() -> None:
    """A dep on a project file that is not there makes ``dvc repro`` fail: name it here."""
    missing = [f"{name}: {d}" for name, body in stage_templates(load_dvc()).items()
               for d in dep_paths(body)
               if d.split("/")[0] in PACKAGES and not (ROOT / d).exists()]
    assert not missing, f"dvc.yaml: deps that do not exist: {missing}"


def test_removed_dep_is_reported() -> None:
    """Dropping a needed dep from (a copy of) dvc.yaml is caught, for every stage."""
    dvc = load_dvc()
    for name, body in stage_templates(dvc).items():
        module = CMD.search(body["cmd"]).group(1)
        own = module_file(ROOT, module).relative_to(ROOT).as_posix()
        for victim in (own, "meshedup/core/config.py"):
            broken = copy.deepcopy(dvc)
            tmpl = stage_templates(broken)[name]
            tmpl["deps"] = [d for d in tmpl["deps"] if d != victim]
            assert victim in uncovered(broken).get(name, []), f"{name}: removing {victim} went unnoticed"


def test_removed_folder_dep_is_reported() -> None:
    """A folder dep (meshedup/render for render) covers its files; removing it is caught."""
    dvc = load_dvc()
    tmpl = stage_templates(dvc)["render"]
    assert "meshedup/render" in dep_paths(tmpl)
    tmpl["deps"] = [d for d in tmpl["deps"] if d != "meshedup/render"]
    gaps = uncovered(dvc)["render"]
    # the stage reaches the lazily imported backends only through meshedup/render
    assert {"meshedup/render/pyrender_backend.py", "meshedup/render/raycast_backend.py",
            "meshedup/render/__init__.py"} <= set(gaps)


# ----------------------------------------------------------------------------- the walker itself
def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)


def test_closure_follows_lazy_relative_and_parent_imports(tmp_path: Path) -> None:
    _write(tmp_path, {
        "pipeline/__init__.py": "",
        "pipeline/st.py": "from meshedup.a import f\nimport os\n",
        "meshedup/__init__.py": "",
        "meshedup/a.py": "def f():\n    from meshedup.sub import lazy  # lazy, in a function\n",
        "meshedup/sub/__init__.py": "from .rel import x\n",
        "meshedup/sub/lazy.py": "from meshedup import b, CONST\n",
        "meshedup/sub/rel.py": "from ..c import y\n",
        "meshedup/b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import meshedup.typing_only\n"
                         "else:\n    import meshedup.d\n",
        "meshedup/c.py": "",
        "meshedup/d.py": "",
        "meshedup/typing_only.py": "",
        "meshedup/unused.py": "",
    })
    assert import_closure(tmp_path, "pipeline.st") == {
        "pipeline/__init__.py", "pipeline/st.py", "meshedup/__init__.py", "meshedup/a.py",
        "meshedup/sub/__init__.py", "meshedup/sub/lazy.py", "meshedup/sub/rel.py",
        "meshedup/b.py", "meshedup/c.py", "meshedup/d.py"}


def test_coverage_by_file_and_folder() -> None:
    deps = ["meshedup/render", "meshedup/io/kitti.py"]
    assert covered("meshedup/render/gl.py", deps) and covered("meshedup/io/kitti.py", deps)
    assert not covered("meshedup/renderer.py", deps)  # a prefix that is not a folder
    assert not covered("meshedup/io/kitti_raw.py", deps)


@pytest.mark.parametrize("cmd", ["python -m pipeline.nope a b", "dvc exp run"])
def test_bad_cmd_is_reported(cmd: str) -> None:
    dvc = {"stages": {"s": {"cmd": cmd, "deps": []}}}
    with pytest.raises(AssertionError, match="stage 's'"):
        uncovered(dvc)


# ----------------------------------------------------------------------------- folder deps and bytecode
def test_bytecode_does_not_change_folder_deps() -> None:
    """Python writes ``__pycache__/*.pyc`` beside the modules it imports (unless
    PYTHONDONTWRITEBYTECODE is set): inside a folder dep, DVC must leave them out of its hash,
    or importing the package makes every stage depending on that folder stale."""
    from dvc.repo import Repo

    folders = sorted({d for body in stage_templates(load_dvc()).values() for d in dep_paths(body)
                      if d.split("/")[0] in PACKAGES and (ROOT / d).is_dir()})
    assert folders, "dvc.yaml has no folder dep on project code: nothing to check"
    with Repo(str(ROOT)) as repo:
        ignore = repo.dvcignore
        for d in folders:
            source = next((ROOT / d).glob("*.py"))
            cache = ROOT / d / "__pycache__"
            assert ignore.is_ignored_dir(str(cache)), f".dvcignore: {d}/__pycache__ is hashed"
            assert ignore.is_ignored_file(str(cache / f"{source.stem}.cpython-311.pyc")), d
            assert ignore.is_ignored_file(str(source.with_suffix(".pyc"))), d
            assert not ignore.is_ignored_file(str(source)), f".dvcignore hides the source {source}"


def test_dvc_reads_yaml_with_the_c_loader() -> None:
    """pyproject installs ruamel.yaml.clib: DVC's safe loads of params.yaml and dvc.yaml (around
    every stage) run in C, and give what the pure-Python loader gives on the project's files."""
    from ruamel.yaml import YAML

    fast, pure = YAML(typ="safe"), YAML(typ="safe", pure=True)
    assert fast.Parser is not None and fast.Parser.__name__ == "CParser", \
        "ruamel.yaml.clib is not installed: run .ci/setup (pyproject.toml pins it)"
    for name in ("params.yaml", "dvc.yaml"):
        text = (ROOT / name).read_text()
        assert fast.load(text) == pure.load(text), name
