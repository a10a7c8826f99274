"""`solve --save` killed (SIGKILL) at random moments: the project file always loads and holds either
the old or the new content; two `solve --save` at once both keep their results (issue 16)."""
from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from triplet_at.core.project_file import content_without_results, load_project

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "resources" / "synthetic" / "synthetic-strip.tat"
KILLS = 30


def _solve(project: Path, method: str = "triplets") -> subprocess.Popen:
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    return subprocess.Popen([sys.executable, "-m", "triplet_at", "solve", str(project), "--method", method, "--save"],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def test_killed_solve_save_leaves_old_or_new(tmp_path):
    project = tmp_path / "p.tat"
    shutil.copy(SAMPLE, project)
    old = load_project(project)
    t0 = time.monotonic()
    assert _solve(project).wait(60) == 0
    duration = time.monotonic() - t0
    assert "triplets" in load_project(project).results
    rng = random.Random(16)
    outcomes = {"old": 0, "new": 0}
    for k in range(KILLS):
        shutil.copy(SAMPLE, project)
        proc = _solve(project)
        # half the kills anywhere in the run, half near its end, where the save happens
        delay = rng.uniform(0, duration) if k % 2 else rng.uniform(0.8 * duration, 1.1 * duration)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        now = load_project(project)  # never corrupt
        assert content_without_results(now) == content_without_results(old)
        if now.results == old.results:
            outcomes["old"] += 1
        else:
            assert set(now.results) == set(old.results) | {"triplets"}
            outcomes["new"] += 1
    assert sum(outcomes.values()) == KILLS
    assert _solve(project).wait(60) == 0  # the next save cleans what the kills left
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]
    print(f"{KILLS} kills: {outcomes}")


def test_two_solves_saving_at_once_keep_both_results(tmp_path):
    project = tmp_path / "p.tat"
    for _ in range(3):
        shutil.copy(SAMPLE, project)
        a, b = _solve(project, "triplets"), _solve(project, "pairs")
        assert a.wait(60) == 0 and b.wait(60) == 0
        results = load_project(project).results
        assert {"triplets", "pairs"} <= set(results), sorted(results)
