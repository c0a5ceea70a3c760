"""bench/bench_pen_datasets.py: `--extend` adds runs to the pen record without touching its other rows, and the
record's tables are what its rows give (never typed in). Nothing is trained here."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_pen_datasets as bench  # noqa: E402 - the bench folder is not a package

MIXED = "dapg/pen/mixed-v0"


def _row(method: str, seed: int, score: float, steps: int, dataset: str = MIXED) -> dict:
    algo = {"BC": "bc", "%BC": "bc", "IQL": "iql", "DT": "dt"}[method]
    return {"dataset": dataset, "method": method, "algo": algo, "preset": "tutorial",
            "overrides": {"top_fraction": 0.25} if method == "%BC" else {}, "seed": seed,
            "final_normalized_score": score, "steps": steps}


def _record() -> dict:
    rows = [_row(m, s, base + s, 700 if m == "DT" else 50_000)
            for m, base in (("BC", 10.0), ("%BC", 60.0), ("IQL", 40.0), ("DT", 64.0)) for s in (0, 1, 2)]
    rec = {"protocol": {"steps": 50_000}, "dt_protocol": {"steps": 700}, "runs": rows, "command": "the first"}
    rec["summary"] = bench.summarize(rows)
    rec["comparisons"] = bench.comparisons(rec["summary"])
    return rec


def test_extend_keeps_the_rows_and_puts_other_budgets_apart():
    rec = _record()
    new = [_row("DT", s, 75.0 + 5 * s, 3000) for s in (0, 1, 2)] + [_row("IQL", 0, 33.0, 10_000)]
    out = bench.extend_record(rec, new, {"command": "the second"})
    assert out["runs"][:len(rec["runs"])] == rec["runs"] and out["runs"][len(rec["runs"]):] == new
    # the record's own table is unchanged: the new runs are at other budgets
    assert out["summary"] == rec["summary"] and out["comparisons"] == rec["comparisons"]
    others = out["other_budgets"]["summary"][MIXED]
    assert others["DT at 3000 steps"]["values"] == [75.0, 80.0, 85.0] and others["DT at 3000 steps"]["n"] == 3
    assert others["IQL at 10000 steps"]["n"] == 1
    cmp = out["other_budgets"]["comparisons"][MIXED]
    assert cmp["DT at 3000 steps beats IQL"] is True and cmp["DT at 3000 steps beats %BC"] is True
    assert cmp["DT beats DT at 3000 steps"] is False
    assert not any("IQL at 10000 steps" in k for k in cmp)  # one seed has no spread: not compared
    assert all("at" in k for k in cmp)  # only the pairs with a method at another budget
    assert out["extended_by"] == [{"command": "the second", "replaced": 0}]
    assert rec.get("extended_by") is None  # the record given is left as it was


def test_extend_replaces_a_rerun_row_and_recomputes_the_summary():
    rec = _record()
    again = _row("BC", 1, 99.0, 50_000)  # the same dataset, method, budget and seed: it replaces the old row
    out = bench.extend_record(rec, [again], {"command": "again"})
    assert len(out["runs"]) == len(rec["runs"]) and again in out["runs"]
    assert out["summary"][MIXED]["BC"]["values"] == [10.0, 99.0, 12.0]
    assert out["extended_by"][0]["replaced"] == 1 and out["other_budgets"] == {"summary": {}, "comparisons": {}}


def test_each_budget_has_its_own_run_folder():
    args = argparse.Namespace(seeds=[0], datasets=[MIXED], methods=["DT", "IQL"], top_fraction=0.25,
                              runs="runs", minari_path=None, steps=10_000, dt_steps=3000, eval_every=0,
                              eval_episodes=20, final_episodes=100)
    names = [Path(job["out"]).name for _, job in bench.jobs(args)]
    assert names == ["mixed-v0_DT_3000steps_s0", "mixed-v0_IQL_10000steps_s0"]
    args.steps, args.dt_steps = 50_000, 700  # the record's own budgets keep the record's folder names
    assert [Path(job["out"]).name for _, job in bench.jobs(args)] == ["mixed-v0_DT_s0", "mixed-v0_IQL_s0"]


@pytest.mark.parametrize("extra, says", [([], "no record"), (["--methods", "DT"], "--dt-steps")])
def test_extend_refuses_what_it_cannot_do(tmp_path, capsys, extra, says):
    json_path = tmp_path / "pen.json"
    if says != "no record":
        json_path.write_text(json.dumps(_record()))
    with pytest.raises(SystemExit) as e:
        bench.main(["--extend", "--minari-path", str(tmp_path), "--json", str(json_path), *extra])
    assert e.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]  # argparse's usage, then the one line of the error
    assert "error: --extend" in last and says.replace("no record", "there is none") in last


def test_the_committed_record_is_what_its_rows_give():
    """bench/results/pen_datasets.json's tables are recomputed from its rows (`--extend` wrote them that way)."""
    path = ROOT / "bench" / "results" / "pen_datasets.json"
    if not path.exists():
        pytest.skip("no pen_datasets.json record")
    rec = json.loads(path.read_text())
    if not rec.get("extended_by"):
        pytest.skip("the record was never extended")
    again = bench.extend_record(dict(rec, extended_by=rec["extended_by"][:-1]), [], rec["extended_by"][-1])
    assert again["summary"] == rec["summary"] and again["comparisons"] == rec["comparisons"]
    assert again["other_budgets"] == rec["other_budgets"]
