"""Lesson 5 runs end to end with --quick anywhere (it generates its own tiny pen dataset)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _env(tmp_path):
    env = dict(os.environ, OFFLINE_RL_THREADS="1", MPLBACKEND="Agg", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    env["MINARI_DATASETS_PATH"] = str(tmp_path / "empty_minari")  # no D4RL/pen/human-v2 here
    return env


def test_lesson5_quick_through_the_cli(tmp_path):
    out = tmp_path / "out"
    # `offline-rl lesson 5` forwards the lesson's own options (--steps here).
    proc = subprocess.run([sys.executable, "-m", "offline_rl.cli", "lesson", "5", "--quick", "--out", str(out),
                           "--steps", "150"], env=_env(tmp_path), cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["numbers"]["dataset"] == "tiny/pen/noise-v0" and "generated" in s["numbers"]["dataset_source"]
    assert s["numbers"]["episode_steps"] == 25
    assert s["claims"], "the lesson made no claims"
    assert all(s["claims"].values()), {k: s["claim_details"][k] for k, v in s["claims"].items() if not v}
    assert (out / "iql_pen_curves.png").stat().st_size > 1000
    assert s["numbers"]["final_normalized_score"] is not None
    if "video_error" not in s["numbers"]:
        assert (out / "iql_pen_episode.gif").stat().st_size > 1000


def test_lesson5_without_data_says_what_to_do(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "lessons" / "05_iql_adroit_pen.py"), "--out", str(tmp_path)],
                          env=_env(tmp_path), cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "D4RL/pen/human-v2" in proc.stderr and "dapg/pen/expert-25ep-v0" in proc.stderr
