"""Crash safety: a writer process killed with SIGKILL at random points, again and again, then resumed.

After every kill the campaign must open, pass ``check`` and hold every test whose ``stored`` line the
writer printed (``add_test`` returned).  The last run finishes the plan: no duplicates, no gaps.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import dataset

ROOT = Path(__file__).resolve().parents[2]
N_SAMPLES = 16
N_KILLS = 8


def _start(path: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "tests.dataset._kill_writer", str(path), str(N_SAMPLES)],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_sigkill_at_random_points_loses_nothing_that_was_stored(tmp_path):
    rng = np.random.default_rng(20261213)
    path = tmp_path / "tpu-a.h5"
    stored: list[str] = []
    kills = 0
    mid_write = 0  # kills that caught a file half-written (leftover temp file or index one behind)
    for _ in range(N_KILLS):
        proc = _start(path)
        # wait for one test to be stored (so each run makes progress), then kill at a random moment
        # within roughly one more test's write
        line = proc.stdout.readline()
        if not line:  # the writer finished the plan before we could kill it
            proc.wait(timeout=30)
            break
        stored.append(line.split()[1])
        time.sleep(rng.uniform(0.0, 0.25))
        proc.send_signal(signal.SIGKILL)
        out, _ = proc.communicate(timeout=30)
        stored += [ln.split()[1] for ln in out.splitlines() if ln.startswith("stored ")]
        if proc.returncode == -signal.SIGKILL:
            kills += 1
        report = dataset.check(path)
        assert report.ok, report.problems
        mid_write += any("leftover" in w or "behind" in w for w in report.warnings)
        table = dataset.load(path)
        assert set(stored) <= set(table["sample_id"]), (stored, table["sample_id"].tolist())
        assert (table["status"] == "ok").all()
    # the test proves nothing unless the writer was killed mid-campaign, and at least once mid-file
    assert kills >= 4 and mid_write >= 1, (kills, mid_write)
    proc = _start(path)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    report = dataset.check(path)
    assert report.ok, report.problems
    assert not any("leftover" in w or "behind" in w for w in report.warnings), report.warnings
    table = dataset.load(path)
    expected = [f"S{i + 1:02d}" for i in range(N_SAMPLES)]
    assert table["sample_id"].tolist() == expected  # no gaps, plan order
    tests = dataset.list_tests(path)
    assert tests["attempt"].tolist() == [1] * N_SAMPLES  # no duplicates: the killed one was redone, once
