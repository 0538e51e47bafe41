"""Stage command lines: options may come before or after the trailing key=value overrides; exit
statuses: bad input 2, a missing platform 3, a bug its traceback and 1."""

from __future__ import annotations

import argparse
import ast
import importlib
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from meshedup.core.errors import EnvironmentUnavailable, InputError
from pipeline._stage import run_stage

ROOT = Path(__file__).resolve().parents[1]


def test_option_before_overrides_is_parsed(capsys) -> None:
    seen = {}

    def paths(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("src", type=Path)
        ap.add_argument("--truth", type=Path, default=None)

    def main(args: argparse.Namespace, params) -> str:
        seen.update(src=args.src, truth=args.truth, epochs=params.train.epochs)
        return "ok"

    # the evaluate stage's shape: positional paths, then --truth DIR, then overrides
    run_stage("t", paths, main, ["data/x", "--truth", "data/truth", "train.epochs=3"])
    assert seen == {"src": Path("data/x"), "truth": Path("data/truth"), "epochs": 3}
    run_stage("t", paths, main, ["data/x", "train.epochs=4", "--truth", "data/t2"])
    assert seen == {"src": Path("data/x"), "truth": Path("data/t2"), "epochs": 4}


# ----------------------------------------------------------------------------- exit statuses
def _no_paths(ap: argparse.ArgumentParser) -> None:
    pass


def _raising(exc: BaseException):
    def main(args: argparse.Namespace, params) -> str:
        raise exc
    return main


def _run(exc: BaseException) -> None:
    run_stage("t", _no_paths, _raising(exc), ["--params", str(ROOT / "params.yaml")])


@pytest.mark.parametrize("exc,status", [
    (InputError("data/x.zarr: bad"), 2),
    (FileNotFoundError("data/x.zarr: not found"), 2),
    (EnvironmentUnavailable("no headless OpenGL; install libegl1"), 3),
])
def test_user_errors_exit_with_one_line(exc, status, caplog, monkeypatch) -> None:
    monkeypatch.delenv("MESHEDUP_TRACEBACK", raising=False)
    with caplog.at_level(logging.ERROR, logger="meshedup"), pytest.raises(SystemExit) as e:
        _run(exc)
    assert e.value.code == status
    [rec] = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert rec.getMessage() == f"{type(exc).__name__}: {exc}" and rec.exc_info is None


@pytest.mark.parametrize("exc", [ValueError("operands could not be broadcast (3,) (4,)"),
                                 RuntimeError("CUDA error: device-side assert"), KeyError("x"),
                                 TypeError("unsupported operand")])
def test_bugs_propagate(exc) -> None:
    """A shape bug or a torch error is not the user's fault: it keeps its traceback (exit 1)."""
    with pytest.raises(type(exc)) as e:
        _run(exc)
    assert e.value is exc


def test_traceback_variable_shows_input_errors_traceback(caplog, monkeypatch) -> None:
    monkeypatch.setenv("MESHEDUP_TRACEBACK", "1")
    with caplog.at_level(logging.ERROR, logger="meshedup"), pytest.raises(SystemExit) as e:
        _run(InputError("data/x.zarr: bad"))
    assert e.value.code == 2
    [rec] = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert rec.exc_info and isinstance(rec.exc_info[1], InputError)


_SCRIPT = """
import sys
from meshedup.core.errors import InputError
from pipeline._stage import run_stage
exc = {"input": InputError("data/x.zarr: bad input"), "bug": ValueError("shape (3,) != (4,)")}[sys.argv[1]]
def main(args, params):
    raise exc
run_stage("t", lambda ap: None, main, [])
"""


@pytest.mark.parametrize("kind,env,status,traceback", [
    ("input", {}, 2, False), ("input", {"MESHEDUP_TRACEBACK": "1"}, 2, True), ("bug", {}, 1, True)])
def test_exit_status_of_a_process(kind, env, status, traceback) -> None:
    e = {k: v for k, v in os.environ.items() if k != "MESHEDUP_TRACEBACK"} | env
    res = subprocess.run([sys.executable, "-c", _SCRIPT, kind], cwd=ROOT, env=e,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == status, res.stderr
    assert ("Traceback (most recent call last)" in res.stderr) == traceback, res.stderr
    if kind == "input":
        assert "InputError: data/x.zarr: bad input" in res.stderr


def _error_classes() -> list[tuple[str, str]]:
    """(module, class) of every class named ``*Error`` or ``*Unavailable`` under meshedup/."""
    out = []
    for path in sorted((ROOT / "meshedup").rglob("*.py")):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ClassDef) and node.name.endswith(("Error", "Unavailable")):
                out.append((module, node.name))
    return out


def test_project_errors_have_one_base() -> None:
    """Each module's error class is an InputError (or, for what the machine lacks,
    EnvironmentUnavailable), so the stage reports it as the user's to fix."""
    found = _error_classes()
    names = {name for _, name in found}
    assert {"ConfigError", "KittiFormatError", "StoreError", "DataError", "MetricsError", "ExrError",
            "FusionError", "QualityError", "MeshError", "FillerError", "RendererUnavailable",
            "BackendUnavailable"} <= names
    for module, name in found:
        cls = getattr(importlib.import_module(module), name)
        base = EnvironmentUnavailable if name.endswith("Unavailable") else InputError
        assert issubclass(cls, base), f"{module}.{name} is not a {base.__name__}"
