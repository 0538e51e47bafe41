"""The synthesize stage gives the same bytes on another CPU (another instruction set).

Two machines are simulated on this one: llvmpipe's SIMD width (``LP_NATIVE_VECTOR_WIDTH``,
256 vs 128 bits), numpy's dispatched SIMD kernels (``NPY_DISABLE_CPU_FEATURES`` turns off every
dispatch target above numpy's baseline, e.g. X86_V3 = AVX2/FMA3 and X86_V4/AVX512 on x86-64) and,
on x86-64, OpenBLAS's kernel (``OPENBLAS_CORETYPE=Nehalem``, SSE only, instead of the one chosen
for this CPU) and Mesa's CPU detection (``GALLIUM_OVERRIDE_CPU_CAPS=sse4.1``: what llvmpipe sees
on an x86-64 CPU without AVX). The first machine leaves ``GALLIUM_OVERRIDE_CPU_CAPS`` unset, so
the stage pins llvmpipe's instruction set itself (meshedup.render.gl.pin_llvmpipe_isa), as on a
fresh machine; without that pin this CPU's AVX2 path draws a few edge pixels differently.
The stage runs as DVC runs it (``python -m pipeline.synthesize``, a subprocess, so each setting
is read at library start-up) and every file of its cached output must be byte-identical, with
meta.json free of any description of the machine (renderer string, CPU, host name, timings).
"""

from __future__ import annotations

import json
import os
import platform
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / "params.yaml"
# Quarter-size KITTI camera, 3 frames, a sparse lidar, one moving car (the default's).
TINY = ["synth.frames=3", "synth.image_width=310", "synth.image_height=94",
        f"synth.focal={718.856 / 4}", f"synth.cx={607.1928 / 4}", f"synth.cy={185.2157 / 4}",
        "synth.lidar.azimuth_steps=360", "synth.lidar.rings=16", "synth.scene.margin_ahead=50.0"]


def _numpy_dispatch_targets() -> list[str]:
    """numpy's dispatched (non-baseline) SIMD targets: the ones NPY_DISABLE_CPU_FEATURES may
    name (naming a baseline feature is an error at import)."""
    from numpy._core import _multiarray_umath as mu

    return [str(t) for t in getattr(mu, "__cpu_dispatch__", [])]


SIMULATED = ("LP_NATIVE_VECTOR_WIDTH", "NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE",
             "GALLIUM_OVERRIDE_CPU_CAPS")


def _isa_env(width: int, native: bool) -> dict[str, str]:
    """This machine with llvmpipe at ``width`` bits; unless ``native``, numpy's SIMD dispatch off
    and, on x86-64, OpenBLAS's SSE-only Nehalem kernel and Mesa told the CPU has no AVX."""
    env = {k: v for k, v in os.environ.items() if k not in SIMULATED}
    env["LP_NATIVE_VECTOR_WIDTH"] = str(width)
    targets = _numpy_dispatch_targets()
    if not native and targets:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(targets)
    if not native and platform.machine().lower() in ("x86_64", "amd64"):
        env["OPENBLAS_CORETYPE"] = "Nehalem"
        env["GALLIUM_OVERRIDE_CPU_CAPS"] = "sse4.1"
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


def _synthesize(out: Path, env: dict[str, str]) -> str:
    """Run the stage into ``out``; its stderr (one line names the GL renderer)."""
    cmd = [sys.executable, "-m", "pipeline.synthesize", "--params", str(PARAMS), "00", str(out), *TINY]
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stderr[-4000:]}"
    return res.stderr


def _renderer(log: str) -> str:
    m = re.search(r"OpenGL renderer: (.+)$", log, re.M)
    assert m, f"the stage logged no OpenGL renderer:\n{log[-2000:]}"
    return m.group(1).strip()


def _strings(obj: object) -> list[str]:
    """Every key and string value of a parsed JSON document."""
    if isinstance(obj, dict):
        return [s for k, v in obj.items() for s in (str(k), *_strings(v))]
    if isinstance(obj, list):
        return [s for v in obj for s in _strings(v)]
    return [obj] if isinstance(obj, str) else []


def _files(root: Path) -> dict[str, Path]:
    return {p.relative_to(root).as_posix(): p for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def two_isas(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    """The same sequence synthesized as on an AVX2 machine and as on an SSE-only one."""
    tmp = tmp_path_factory.mktemp("cross_isa")
    runs = {}
    for name, width, native in (("wide", 256, True), ("narrow", 128, False)):
        out = tmp / name / "raw"
        out.parent.mkdir()
        runs[name] = (out, _synthesize(out, _isa_env(width, native)))
    return runs


def test_numpy_accepts_the_disabled_features() -> None:
    """The narrow setting really turns numpy's SIMD dispatch off (and numpy starts with it)."""
    env = _isa_env(128, native=False)
    code = ("from numpy._core import _multiarray_umath as mu; import json; "
            "print(json.dumps({t: bool(mu.__cpu_features__.get(t)) for t in mu.__cpu_dispatch__}))")
    res = subprocess.run([sys.executable, "-W", "error", "-c", code], env=env, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    assert not any(json.loads(res.stdout).values()), res.stdout


@pytest.mark.slow
def test_synthesize_is_byte_identical_across_instruction_sets(two_isas: dict[str, tuple[Path, str]]) -> None:
    (wide, log_wide), (narrow, log_narrow) = two_isas["wide"], two_isas["narrow"]
    gl = {n: _renderer(log) for n, log in (("wide", log_wide), ("narrow", log_narrow))}
    if "llvmpipe" in gl["wide"]:   # the simulated machines really differ
        assert "256 bits" in gl["wide"] and "128 bits" in gl["narrow"], gl
    a, b = _files(wide), _files(narrow)
    assert sorted(a) == sorted(b), f"file sets differ: {sorted(set(a) ^ set(b))}"
    differing = [k for k in a if a[k].read_bytes() != b[k].read_bytes()]
    assert not differing, (f"{len(differing)} of {len(a)} files differ between LP_NATIVE_VECTOR_WIDTH "
                           f"256 and 128 (+ numpy SIMD off, OpenBLAS Nehalem, Mesa without AVX); first: {differing[0]}")


@pytest.mark.slow
def test_meta_describes_no_machine(two_isas: dict[str, tuple[Path, str]]) -> None:
    """meta.json (cached, hashed by DVC) holds no renderer, CPU, host name or timing."""
    out, log = two_isas["wide"]
    meta = json.loads((out / "meta.json").read_text())
    assert not {"gl_renderer", "renderer", "timings", "seconds", "host", "hostname", "cpu"} & set(meta)
    strings = _strings(meta)
    renderer = _renderer(log)
    cpu = ""
    if Path("/proc/cpuinfo").exists():
        m = re.search(r"^model name\s*:\s*(.+)$", Path("/proc/cpuinfo").read_text(), re.M)
        cpu = m.group(1).strip() if m else ""
    for machine in filter(None, [renderer, *renderer.split(" / "), cpu, "llvmpipe"]):
        hits = [s for s in strings if machine in s]
        assert not hits, f"meta.json names the machine ('{machine}'): {hits[0][:200]}"
    assert socket.gethostname() not in strings, "meta.json holds the host name"


def test_llvmpipe_isa_pin_respects_the_user(monkeypatch: pytest.MonkeyPatch) -> None:
    from meshedup.core import isa
    from meshedup.render import gl

    monkeypatch.setenv(gl.LLVMPIPE_CPU_CAPS_ENV, "avx")
    assert gl.pin_llvmpipe_isa() == "avx" and os.environ[gl.LLVMPIPE_CPU_CAPS_ENV] == "avx"
    monkeypatch.delenv(gl.LLVMPIPE_CPU_CAPS_ENV)
    monkeypatch.setattr(isa.platform, "machine", lambda: "aarch64")
    assert gl.pin_llvmpipe_isa() is None and gl.LLVMPIPE_CPU_CAPS_ENV not in os.environ
    monkeypatch.setattr(isa.platform, "machine", lambda: "x86_64")
    assert gl.pin_llvmpipe_isa() == gl.LLVMPIPE_CPU_CAPS == os.environ[gl.LLVMPIPE_CPU_CAPS_ENV]


@pytest.mark.parametrize("shapes", [((5, 3), (3, 3)), ((3,), (3,)), ((5, 3), (3,)), ((3, 3), (3,)),
                                    ((1, 4, 4), (6, 4, 4)), ((3,), (3, 4))])
def test_exact_products_match_matmul(shapes: tuple[tuple[int, ...], tuple[int, ...]]) -> None:
    import numpy as np

    from meshedup.core.exact import mm, norm, rigid_inverse
    from meshedup.synth.trajectory import rotation

    rng = np.random.default_rng(0)
    a, b = rng.normal(size=shapes[0]), rng.normal(size=shapes[1])
    got, want = mm(a, b), a @ b
    assert np.shape(got) == np.shape(want) and np.allclose(got, want, rtol=1e-14, atol=1e-14)
    v = a.reshape(-1)[:3]
    assert np.isclose(norm(v), np.linalg.norm(v), rtol=1e-15)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation(np.array([1.0, 2.0, 3.0]), 30.0), [1.0, -2.0, 3.0]
    assert np.allclose(rigid_inverse(T), np.linalg.inv(T), atol=1e-14)


def test_affine_inverse_matches_lapack_where_the_rotation_is_not_orthonormal() -> None:
    import numpy as np

    from meshedup.core.exact import affine_inverse

    rng = np.random.default_rng(1)
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, :3] += 1e-3 * rng.normal(size=(3, 3, 3))  # a calibration rotation printed to a few digits
    T[:, :3, 3] = rng.normal(size=(3, 3))
    assert np.allclose(affine_inverse(T), np.linalg.inv(T), rtol=0, atol=1e-14)
    assert np.allclose(affine_inverse(T) @ T, np.eye(4), atol=1e-14)
    with pytest.raises(ValueError, match="affine"):
        affine_inverse(np.ones((4, 4)))


_RAW_POSES = """
from pathlib import Path
from meshedup.io.kitti_raw import read_drive
d = read_drive(Path({drive!r}))
print(d.poses.tobytes().hex(), d.calib.T_cam0_velo.tobytes().hex())
"""


def test_kitti_raw_poses_are_the_same_bits_on_another_cpu() -> None:
    """The oxts -> pose conversion of the repository's real snippet as on this CPU and with
    numpy's SIMD dispatch off and OpenBLAS's Nehalem kernel (the same bits: under the BLAS
    products it had 23 of 48 pose elements differ by up to 2.2e-16, which reached the
    rendered features)."""
    drive = ROOT / "tests/data/kitti_raw/2011_09_26/2011_09_26_drive_0013_sync"
    out = []
    for native in (True, False):
        res = subprocess.run([sys.executable, "-c", _RAW_POSES.format(drive=str(drive))], cwd=ROOT,
                             env=_isa_env(256 if native else 128, native), capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 0, res.stderr[-2000:]
        out.append(res.stdout)
    assert out[0] == out[1], "the real snippet's poses differ between the two simulated CPUs"


_TRAIN_SCRIPT = """
import hashlib, sys
from pathlib import Path
import pipeline  # pins torch's CPU instruction set before torch loads (meshedup.core.isa)
import torch
sys.path.insert(0, {tests!r})
from fixtures_learning import TINY_OVERRIDES
from meshedup.core.config import load_params
from meshedup.learn.train import fold_stores, train_model
p = load_params({params!r}, TINY_OVERRIDES + ["model.prior=nearest"])
feats, gts = fold_stores(p, "06", Path({fdir!r}), Path({gdir!r}))
res = train_model(p, feats, gts, Path({out!r}), checkpoint_dir=Path({out!r}) / "ck")
h = hashlib.sha256()
for k, v in sorted(res.model.state_dict().items()):
    h.update(k.encode()); h.update(v.numpy().tobytes())
print(torch.backends.cpu.get_cpu_capability(), h.hexdigest())
"""


@pytest.mark.slow
def test_training_gives_the_same_bytes_with_and_without_avx512(tmp_path: Path) -> None:
    """A stage's training on this CPU as it is (AVX-512 kernels where it has them, unless the
    pin works) and as an AVX2-only CPU runs it (both variables set by hand): the same weights."""
    from fixtures_learning import write_sequences
    from meshedup.core.isa import CPU_ISA_ENV

    if platform.machine().lower() not in ("x86_64", "amd64"):
        pytest.skip("the pin is for x86 CPUs")
    fdir, gdir = write_sequences(tmp_path / "stores", n=4, h=36, w=44)
    root = Path(__file__).resolve().parents[1]
    out = {}
    for name, extra in (("as is", {}), ("avx2 only", CPU_ISA_ENV)):
        env = {k: v for k, v in os.environ.items() if k not in CPU_ISA_ENV}
        env.update(extra)
        script = _TRAIN_SCRIPT.format(tests=str(root / "tests"), params=str(root / "params.yaml"),
                                      fdir=str(fdir), gdir=str(gdir), out=str(tmp_path / name.replace(" ", "_")))
        r = subprocess.run([sys.executable, "-c", script], cwd=root, env=env, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        out[name] = r.stdout.split()[-2:]
    assert out["as is"][0] != "AVX512", "the stage's torch runs AVX-512 kernels: the pin did not apply"
    assert out["as is"][1] == out["avx2 only"][1]


def test_cpu_isa_pin_respects_the_user(monkeypatch: pytest.MonkeyPatch) -> None:
    from meshedup.core import isa

    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "ALL")
    monkeypatch.delenv("ATEN_CPU_CAPABILITY", raising=False)
    monkeypatch.setattr(isa.platform, "machine", lambda: "x86_64")
    assert isa.pin_cpu_isa() == {"ONEDNN_MAX_CPU_ISA": "ALL", "ATEN_CPU_CAPABILITY": "avx2"}
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA")
    monkeypatch.delenv("ATEN_CPU_CAPABILITY")
    monkeypatch.setattr(isa.platform, "machine", lambda: "aarch64")
    assert isa.pin_cpu_isa() == {} and "ONEDNN_MAX_CPU_ISA" not in os.environ
