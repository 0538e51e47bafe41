"""A stage killed mid-way (SIGKILL) leaves no output that DVC or the next stage takes for
complete, and ``dvc repro`` afterwards rebuilds outputs identical to an uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from project_copy import make_copy, env, run

pytestmark = pytest.mark.slow


def _out_hash(project: Path, stage: str) -> str:
    lock = yaml.safe_load((project / "dvc.lock").read_text())
    return lock["stages"][stage]["outs"][0]["md5"]


def test_sigkilled_stage_then_repro_is_identical(tmp_path):
    proj = make_copy(tmp_path / "proj")
    run(["dvc", "repro", "synthesize@00"], proj)
    reference = _out_hash(proj, "synthesize@00")

    proc = subprocess.Popen(["dvc", "repro", "--force", "synthesize@00"], cwd=proj, env=env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    raw = proj / "data" / "raw"
    deadline = time.monotonic() + 300
    while not (tmps := list(raw.glob(".00.tmp-*"))):  # the stage is writing its output
        assert proc.poll() is None, "stage finished before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.01)
    stage_pid = int(tmps[0].name.rsplit("-", 1)[1])    # the temporary is named by the writer's pid
    os.kill(stage_pid, signal.SIGKILL)                 # kill the stage itself, mid-write
    assert proc.wait(timeout=120) != 0                 # dvc reports the failed stage

    assert not (raw / "00").exists()                   # nothing that looks complete
    status = run(["dvc", "status", "synthesize@00"], proj).stdout
    assert "synthesize@00" in status                   # DVC knows it must rerun
    run(["dvc", "repro", "synthesize@00"], proj)        # may restore from DVC's run cache
    assert _out_hash(proj, "synthesize@00") == reference
    # the killed run's temporary is a dot-folder no one reads; the stage's next real run removes it
    run(["dvc", "repro", "--force", "synthesize@00"], proj)
    assert _out_hash(proj, "synthesize@00") == reference
    assert not list(raw.glob(".00.tmp-*"))
