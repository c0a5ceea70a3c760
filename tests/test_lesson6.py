"""Lesson 6 (which method when): --quick runs, reads a pen record, writes its table, figure and claims; the
statistics, the few-expert data and the pen record reader on their own."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offline_rl import pen_protocol
from offline_rl.course import which_method as wm

ROOT = Path(__file__).resolve().parent.parent


PEN = {"dapg/pen/expert-25ep-v0": {"BC": (95.0, 97.0, 99.0), "%BC": (30.0, 40.0, 50.0), "IQL": (100.0, 101.0, 99.0),
                                    "DT": (96.0, 98.0, 97.0)},
       "dapg/pen/mixed-v0": {"BC": (20.0, 25.0, 15.0), "%BC": (60.0, 62.0, 58.0), "IQL": (40.0, 45.0, 50.0),
                             "DT": (60.0, 70.0, 65.0)},
       "dapg/pen/switch-v0": {"BC": (50.0, 55.0, 60.0), "%BC": (55.0, 60.0, 65.0), "IQL": (60.0, 65.0, 70.0),
                              "DT": (70.0, 72.0, 71.0)}}


def _pen_record(path: Path, pen=PEN) -> Path:
    """A tiny record in the format bench/bench_pen_datasets.py writes."""
    summary = {d: {m: {"mean": float(np.mean(v)), "std": float(np.std(v)), "n": len(v), "values": list(v)}
                   for m, v in ms.items()} for d, ms in pen.items()}
    data = {d: {"normalized_mean": 40.0 + i, "top_normalized_mean": 140.0 + i} for i, d in enumerate(pen)}
    path.write_text(json.dumps({"summary": summary, "data": data, "protocol": {"steps": 100, "final_episodes": 10},
                                "dt_protocol": {"steps": 7}, "seeds": [0, 1, 2], "top_fraction": 0.25,
                                "command": "python bench/bench_pen_datasets.py ...", "versions": {}}))
    return path


def test_lesson6_quick_writes_tables_figures_and_claims(tmp_path):
    out = tmp_path / "l6"
    record = _pen_record(tmp_path / "pen_datasets.json")
    env = {**os.environ, "OFFLINE_RL_THREADS": "1", "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, "lessons/06_which_method.py", "--quick", "--out", str(out),
                        "--pen-from", str(record)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert f"pen numbers READ FROM {record}" in p.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["lesson"] == 6 and s["quick"] is True
    returns, curves = s["numbers"]["returns"], s["numbers"]["curves"]
    assert set(returns) == set(wm.DATASETS)
    for d in wm.DATASETS:  # every method on every dataset, 3 seeds each, a curve over every budget
        assert set(returns[d]) == set(wm.METHODS) and all(len(v) == 3 for v in returns[d].values())
        for m in wm.METHODS:
            assert curves[d][m]["steps"] == list(wm.QUICK.of(m))
            assert [row[-1] for row in curves[d][m]["returns"]] == returns[d][m]  # the claims' budget is the last
    expected = {"few_expert_data_is_mostly_poor", "dt_often_beats_value_based"}
    expected |= {f"dt_beats_best_value_based_on_{wm.pen_name(d)}" for d in PEN}
    for d in wm.DATASETS:
        expected |= {f"dt_beats_best_value_based_on_{d}"}
        expected |= {f"{m}_beats_bc_on_{d}" for m in ("filtered_bc", *wm.VALUE_BASED, "dt")}
        expected |= {f"{m}_beats_filtered_bc_on_{d}" for m in ("cql", "iql", "dt")}
    assert set(s["claims"]) == expected and all(isinstance(v, bool) for v in s["claims"].values())
    # The claims are computed from the numbers they report.
    for d in wm.DATASETS:
        r = {m: np.array(v) for m, v in returns[d].items()}
        best_v = max(wm.VALUE_BASED, key=lambda m: r[m].mean())
        assert s["claims"][f"dt_beats_best_value_based_on_{d}"] == bool((r["dt"] > r[best_v]).all())
        assert s["claims"][f"iql_beats_bc_on_{d}"] == bool((r["iql"] > r["bc"]).all())
        assert s["claims"][f"iql_beats_filtered_bc_on_{d}"] == bool((r["iql"] > r["filtered_bc"]).all())
        assert "at budgets 20/40 steps" in s["claim_details"][f"iql_beats_bc_on_{d}"]
    assert s["claims"]["dt_beats_best_value_based_on_pen_mixed"] is True  # 65 - 4.1 > 45 + 4.1 in the tiny record
    assert s["claims"]["dt_beats_best_value_based_on_pen_expert"] is False
    table = (out / "table.md").read_text()
    assert table.count("\n| CartPole ") == 3 and "| pen mixed-v0" in table and "| pen switch-v0" in table
    which = {row["dataset"]: row for row in s["numbers"]["which_method_when"]}
    assert set(which) == {f"CartPole {d}" for d in wm.DATASETS} | {wm.pen_name(d) for d in PEN}
    assert which["pen_mixed"]["highest mean"] == "DT 65.0 ± 4.1" and which["pen_mixed"]["beats every other"] == "no"
    assert which["pen_mixed"]["not separated from it"] == "%BC 60.0 ± 1.6"
    assert len(s["figures"]) == 2
    for f in s["figures"]:  # named relative to the summary's folder
        assert (out / f).exists() and (out / f).stat().st_size > 10_000


def test_lesson6_reads_no_pen_record_when_quick_or_told_none(tmp_path):
    """--quick with the default 'auto' reads nothing (the record is for full runs); the lesson says so."""
    env = {**os.environ, "OFFLINE_RL_THREADS": "1", "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, "lessons/06_which_method.py", "--quick", "--out", str(tmp_path / "l6"),
                        "--seed", "5"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "No pen record read" in p.stdout
    s = json.loads((tmp_path / "l6" / "summary.json").read_text())
    assert s["numbers"]["pen_record"] is None and not any("pen" in c for c in s["claims"])
    assert s["numbers"]["seeds"] == [5, 6, 7]


def test_beats_paired_and_unpaired():
    assert wm.beats_paired([3, 4, 5], [1, 2, 3]) == (True, 3)
    assert wm.beats_paired([3, 1, 5], [1, 2, 3]) == (False, 2)
    assert wm.beats_paired([500, 500, 500], [500, 499, 400]) == (False, 2)  # a tie is not a win
    with pytest.raises(ValueError, match="same seeds"):
        wm.beats_paired([1, 2], [1, 2, 3])
    assert wm.beats_unpaired([10, 12, 14], [1, 2, 3])
    assert not wm.beats_unpaired([10, 30, 50], [5, 10, 15])  # 30 - 16.3 < 10 + 4.1: the bands overlap
    assert not wm.beats_unpaired([1, 2, 3], [10, 12, 14])


def test_few_expert_data_holds_a_few_experts_among_poor_episodes():
    ds = wm.few_expert_dataset(seed=0)
    facts = wm.data_facts(ds)
    assert ds.n_episodes == wm.FEW_EXPERT_EPISODES + wm.FEW_EXPERT_POOR_EPISODES
    assert facts["episodes_at_500"] == wm.FEW_EXPERT_EPISODES
    assert 0.1 < facts["transitions_in_episodes_at_500"] < 0.3 and facts["behaviour_return_mean"] < 60
    again = wm.few_expert_dataset(seed=0)
    assert np.array_equal(ds.rewards.numpy(), again.rewards.numpy())  # seeded
    with pytest.raises(ValueError, match="unknown dataset"):
        wm.make_dataset("expert", 0)


def test_read_pen_record_reads_every_dataset_and_names_bad_files(tmp_path):
    rec = wm.read_pen_record(_pen_record(tmp_path / "r.json"))
    assert list(rec["rows"]) == list(PEN)
    assert rec["rows"]["dapg/pen/mixed-v0"]["scores"] == {"bc": [20.0, 25.0, 15.0], "filtered_bc": [60.0, 62.0, 58.0],
                                                          "iql": [40.0, 45.0, 50.0], "dt": [60.0, 70.0, 65.0]}
    assert rec["rows"]["dapg/pen/mixed-v0"]["data"]["top_normalized_mean"] == 141.0
    assert rec["protocol"]["steps"] == 100 and rec["dt_protocol"]["steps"] == 7
    with pytest.raises(FileNotFoundError, match="no such file"):
        wm.read_pen_record(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    for content, match in (([1, 2], "not the pen datasets record"),
                           ({"summary": {"d": {"CQL": {"values": [1.0]}}}, "protocol": {}}, "unknown method 'CQL'"),
                           ({"summary": {"d": {"BC": {"values": []}}}, "protocol": {}}, "no per-seed 'values'")):
        bad.write_text(json.dumps(content))
        with pytest.raises(ValueError, match=match):
            wm.read_pen_record(bad)


def test_the_repository_record_is_named_by_its_path_in_the_repository():
    if not wm.PEN_RECORD.exists():
        pytest.skip("no bench/results/pen_datasets.json in this checkout")
    rec = wm.read_pen_record(wm.PEN_RECORD)
    assert rec["path"] == "bench/results/pen_datasets.json"
    assert set(rec["rows"]) == {"dapg/pen/expert-25ep-v0", "dapg/pen/mixed-v0", "dapg/pen/switch-v0"}
    assert all(set(row["scores"]) == {"bc", "filtered_bc", "iql", "dt"} for row in rec["rows"].values())


def test_table_and_figure_without_a_pen_record(tmp_path):
    results = {d: {m: [10.0 * (i + 1), 20.0, 30.0] for i, m in enumerate(wm.METHODS)} for d in wm.DATASETS}
    facts = {d: {"behaviour_return_mean": 40.0, "behaviour_return_max": 200.0} for d in wm.DATASETS}
    table = wm.table_markdown(results, facts)
    assert len(table.splitlines()) == 2 + len(wm.DATASETS) and "pen" not in table
    assert "| CartPole weak | 40.0 (200) | 20.0 ± 8.2 | 23.3 ± 4.7 |" in table
    path = wm.plot_comparison(results, facts, None, tmp_path / "fig.png")
    assert path.stat().st_size > 10_000


def test_the_figure_has_a_pen_panel_only_with_pen_scores(tmp_path, monkeypatch):
    """No record: no empty pen axis (the lesson says so in text); a record: the second panel shows it."""
    from offline_rl import plotting

    results = {d: {m: [10.0, 20.0, 30.0] for m in wm.METHODS} for d in wm.DATASETS}
    facts = {d: {"behaviour_return_mean": 40.0, "behaviour_return_max": 200.0} for d in wm.DATASETS}
    panels, save = [], plotting.save
    monkeypatch.setattr(plotting, "save", lambda fig, path, **kw: panels.append(len(fig.axes)) or save(fig, path, **kw))
    wm.plot_comparison(results, facts, None, tmp_path / "none.png")
    wm.plot_comparison(results, facts, wm.read_pen_record(_pen_record(tmp_path / "r.json")), tmp_path / "pen.png",
                       wm.FULL)
    assert panels == [1, 2]
    assert "no pen panel" in "\n".join(wm.pen_lines(None))


def test_pen_lines_say_where_the_numbers_come_from_or_that_there_are_none(tmp_path):
    none = "\n".join(wm.pen_lines(None))
    assert none.startswith("No pen record read") and "--pen-from FILE" in none
    record = _pen_record(tmp_path / "r.json")
    text = "\n".join(wm.pen_lines(wm.read_pen_record(record)))
    assert (f"pen numbers READ FROM {record} (not trained here): BC, %BC and IQL 100 iterations, the DT 7 "
            "(by held-out loss)") in text
    assert "dapg/pen/mixed-v0" in text and "IQL 45.0 ± 4.1" in text and "best quarter 141.0" in text


def test_which_method_rows_use_each_rows_statistic():
    """CartPole rows are paired (higher in every seed); pen rows unpaired (beyond the one-std bands)."""
    results = {"default": {"bc": [10.0, 20.0, 30.0], "filtered_bc": [11.0, 21.0, 31.0], "naive_dqn": [0.0, 0.0, 0.0],
                           "cql": [1.0, 100.0, 1.0], "iql": [12.0, 22.0, 29.0], "dt": [5.0, 5.0, 5.0]}}
    pen = {"rows": {"dapg/pen/mixed-v0": {"scores": {"bc": [10.0, 20.0, 30.0], "filtered_bc": [11.0, 21.0, 31.0],
                                                     "iql": [50.0, 51.0, 52.0], "dt": [5.0, 5.0, 5.0]}, "data": {}}}}
    headers, rows = wm.which_method_rows(results, pen)
    assert headers == ["dataset", "highest mean", "beats every other", "not separated from it", "beat BC", "beat %BC"]
    by = {r[0]: r[1:] for r in rows}
    # CQL has the highest mean (34) from one lucky seed: it is higher in every seed only than naive DQN, so the
    # others stay "not separated" from it, each with its mean +- std (never listed as "not beaten")
    assert by["CartPole default"][:2] == ["CQL 34.0 ± 46.7", "no"]
    assert by["CartPole default"][2] == "BC 20.0 ± 8.2, %BC 21.0 ± 8.2, IQL 21.0 ± 7.0, DT 5.0 ± 0.0"
    # paired: %BC is above BC in every seed (by 1), which the one-std bands would not resolve
    assert by["CartPole default"][3:] == ["%BC", "none"]
    assert by["pen_mixed"] == ["IQL 51.0 ± 0.8", "yes", "none", "IQL", "IQL"]


def test_beats_at_each_budget_and_curves():
    runs = [{"dataset": "weak", "method": m, "seed": s, "curve": {"steps": [1, 2], "final_return": r}}
            for m, per_seed in (("iql", ([5.0, 9.0], [6.0, 9.0])), ("bc", ([6.0, 1.0], [1.0, 2.0])))
            for s, r in enumerate(per_seed)]
    c = wm.curves(runs)
    assert c["weak"]["iql"]["returns"].tolist() == [[5.0, 9.0], [6.0, 9.0]]
    assert wm.beats_at_each_budget(c["weak"]["iql"], c["weak"]["bc"]) == [False, True]
    longer = {"steps": [1, 2, 4], "returns": np.array([[9.0, 0.0, 9.0], [9.0, 0.0, 9.0]])}  # aligned from the top
    assert wm.aligned_budgets(longer, c["weak"]["bc"]) == [(2, 1), (4, 2)]
    assert wm.beats_at_each_budget(longer, c["weak"]["bc"]) == [False, True]
    runs[0]["curve"]["steps"] = [1, 3]
    with pytest.raises(ValueError, match="different budgets"):
        wm.curves(runs)


@pytest.mark.parametrize("method", ["filtered_bc", "iql", "dt"])
def test_a_budget_on_the_curve_is_the_run_trained_for_that_budget(method):
    """Evaluating along the way changes nothing: the curve's return at 6 steps is that of a 6-step run."""
    job = dict(method=method, dataset="weak", seed=1, eval_episodes=2, quick=True, batch_size=32)
    curve = wm.run_job(budgets=(6, 12), **job)
    alone = wm.run_job(budgets=(6,), **job)
    assert curve["curve"]["steps"] == [6, 12] and alone["curve"]["steps"] == [6]
    assert curve["curve"]["returns"][0] == alone["returns"]
    assert curve["final_return"] == curve["curve"]["final_return"][-1] and curve["steps"] == 12


def test_every_method_acts_by_argmax_and_filtered_bc_is_the_pens_filter():
    assert wm.DT_SETTINGS["sample_actions"] is False and wm.DT_QUICK_SETTINGS["sample_actions"] is False
    assert wm.TOP_FRACTION == pen_protocol.TOP_FRACTION
    assert wm.METHODS["filtered_bc"][0] == "bc" and wm.METHOD_SETTINGS["filtered_bc"]["top_fraction"] == 0.25
    r = wm.run_job(method="filtered_bc", dataset="few_expert", seed=0, budgets=(2,), eval_episodes=1, quick=True,
                   batch_size=16)
    assert r["kept"]["of_episodes"] == 204 and 51 <= r["kept"]["episodes"] < 60
    assert r["kept"]["return_mean"] > 2 * r["data"]["behaviour_return_mean"]


def test_run_job_resumes_from_its_cache_and_retrains_when_the_settings_change(tmp_path):
    job = dict(method="bc", dataset="weak", seed=0, budgets=(3,), eval_episodes=1, quick=True, batch_size=16,
               cache_dir=str(tmp_path))
    first = wm.run_job(**job)
    assert "reused" not in first and (tmp_path / "bc_weak_seed0.json").is_file()
    again = wm.run_job(**job)
    assert again["reused"] is True and again["final_return"] == first["final_return"]
    assert again["returns"] == first["returns"] and again["data"] == first["data"]
    changed = wm.run_job(**{**job, "budgets": (2, 4)})
    assert "reused" not in changed and changed["steps"] == 4
    with pytest.raises(ValueError, match="budgets must be positive"):
        wm.run_job(**{**job, "budgets": ()})
