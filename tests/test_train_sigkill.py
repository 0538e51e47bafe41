"""A training run SIGKILLed mid-run resumes from its last checkpoint and ends with exactly the
model an uninterrupted run writes (README, "Design decisions": checkpoints). Runs the stage as DVC does: ``python -m``."""

from __future__ import annotations

import pytest

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from fixtures_learning import TINY_OVERRIDES, write_sequences
from meshedup.learn.checkpoint import CHECKPOINT_NAME
from project_copy import ROOT, env

OVERRIDES = TINY_OVERRIDES + ["train.epochs=25", "train.epochs_low=5"]


def _train(fdir: Path, gdir: Path, out: Path, ck: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "pipeline.train", "--params", str(ROOT / "params.yaml"),
           "--checkpoints", str(ck), "06", str(fdir), str(gdir), str(out), *OVERRIDES]
    return subprocess.Popen(cmd, cwd=ROOT, env=env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_sigkilled_training_resumes_to_the_same_model(tmp_path):
    fdir, gdir = write_sequences(tmp_path / "stores", n=4, h=36, w=44)
    ref = _train(fdir, gdir, tmp_path / "ref", tmp_path / "ck_ref")
    assert ref.wait(timeout=600) == 0, ref.stderr.read()

    ck = tmp_path / "ck"
    proc = _train(fdir, gdir, tmp_path / "run", ck)
    deadline = time.monotonic() + 600
    while not (ck / CHECKPOINT_NAME).is_file():       # at least one epoch is checkpointed
        assert proc.poll() is None, "training ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)                  # somewhere inside a later epoch
    proc.wait()
    assert not (tmp_path / "run" / "model.pt").exists()

    resumed = _train(fdir, gdir, tmp_path / "run", ck)
    _, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err
    assert "resum" in err.lower()                      # it did resume, not start afresh
    assert (tmp_path / "run" / "model.pt").read_bytes() == (tmp_path / "ref" / "model.pt").read_bytes()
