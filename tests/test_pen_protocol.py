"""The pen protocol (`offline_rl.pen_protocol`) and the runner of record runs (`offline_rl.recorded_runs`) load
without torch, so a bench script or a lesson's options can read them fast; and the stand-in sets' recipes use
the protocol's ids (declared once)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from offline_rl import pen_protocol


@pytest.mark.parametrize("module", ["offline_rl.pen_protocol", "offline_rl.recorded_runs"])
def test_importing_loads_no_torch(module):
    code = (f"import json, sys; import {module}; "
            "print(json.dumps(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [], f"importing {module} loaded torch"


def test_the_standin_sets_are_the_protocols_ids():
    from offline_rl import pen_standins

    ids = {pen_protocol.MIXED_ID, pen_protocol.EXPERT_ID, pen_protocol.EXPERT_250_ID, pen_protocol.SWITCH_ID}
    assert set(pen_standins.STANDIN_SETS) == ids
    assert pen_protocol.HUMAN_ID not in ids  # the tutorial's set is downloaded, never built


def test_the_protocols_are_ones_a_run_accepts():
    from offline_rl.runs import RunConfig

    for protocol in (pen_protocol.PROTOCOL, pen_protocol.SWEEP_PROTOCOL):  # LoopConfig checks every number
        config = RunConfig("iql", pen_protocol.MIXED_ID, **protocol)
        assert {k: getattr(config, k) for k in protocol} == protocol
    assert 0.0 < pen_protocol.TOP_FRACTION < 1.0  # a best part and a rest (`best_episodes.top_episodes`)
