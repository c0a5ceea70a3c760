"""Lesson 6's experiment: BC, filtered BC, naive DQN, CQL, IQL and the Decision Transformer on the same data.

- `make_dataset(name, seed)`: the three CartPole datasets (the default mix, a weak mix, and a few expert
  episodes among poor ones);
- `run_job(method, dataset, seed, budgets, ...)`: one (method, dataset, seed) run, trained with the package's
  agents and shared loop and evaluated at every budget of its curve on episodes that depend only on
  (dataset, seed), so every method and budget of a seed faces the same start states. A module-level function,
  so `offline_rl.parallel.run_parallel` can run it in workers;
- `beats_paired` / `beats_unpaired`: the two statistics the lesson's claims use;
- `read_pen_record(path)` / `pen_lines`: BC, %BC, IQL and the DT on the three pen datasets, from the record
  `bench/bench_pen_datasets.py` writes (`bench/results/pen_datasets.json`: the pen protocol costs far more than
  this lesson's budget), and what the lesson says about them (or that no record was read);
- `table_rows` (`table_markdown`), `which_method_rows`, `plot_comparison` and `plot_budget_curves`: the lesson's
  tables and figures.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
import torch

from offline_rl import runs
from offline_rl.checkpoints import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from offline_rl.collect import collect
from offline_rl.course import REPO_ROOT, cartpole, markdown_table
from offline_rl.course.claims import mean_pm_std
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.evaluation import evaluate
from offline_rl.training import train
from offline_rl.utils import configure_threads, read_json, write_json

# Method key -> (the `offline-rl train` algorithm, its label). Keys are claim-name friendly.
METHODS: dict[str, tuple[str, str]] = {
    "bc": ("bc", "BC"),
    "filtered_bc": ("bc", "%BC"),
    "naive_dqn": ("naive-dqn", "naive DQN"),
    "cql": ("cql", "CQL"),
    "iql": ("iql", "IQL"),
    "dt": ("dt", "DT"),
}
VALUE_BASED = ("naive_dqn", "cql", "iql")
IMITATION = ("bc", "filtered_bc")  # the baselines every "beats" claim is against
COLORS = {m: f"C{i}" for i, m in enumerate(METHODS)}  # one colour per method in every panel and figure
DATASETS: dict[str, str] = {
    "default": "the default mix (lessons 1-3): 100 episodes, 70% random actions, 30% the good heuristic",
    "weak": "a weak mix: 100 episodes, 70% random actions, 30% a poor heuristic that ignores the pole's velocity",
    "few_expert": "a few expert episodes among poor ones: 4 episodes of the good heuristic alone (return 500) "
                  "among 200 episodes of the weak mix",
}
FEW_EXPERT_EPISODES, FEW_EXPERT_POOR_EPISODES = 4, 200
# Filtered BC (%BC, the Decision Transformer paper's control): BC on the episodes whose return is in the best
# quarter, the same fraction as the pen record's %BC (`pen_protocol.TOP_FRACTION`), on every dataset.
TOP_FRACTION = 0.25
# Per-method settings: each algorithm's own defaults, plus, for the DT, the CartPole-sized model of lesson 4 with
# a context of 10 steps (CartPole's state is Markov; 10 halves the cost of 20). One action rule for every method:
# the most likely action (argmax), so the DT does not sample (its package default, lesson 4's dial, samples).
DT_SETTINGS = {"preset": "small", "context": 10, "sample_actions": False}
DT_QUICK_SETTINGS = {"preset": "tiny", "sample_actions": False}
# BC is the baseline every claim is against, so it gets its stronger setting here: without observation
# normalization (every agent's default is with it). Measured on these datasets, seeds 0-2, 2000 steps
# (bench/bench_bc_normalization.py, bench/results/bc_normalization.json): the mean returns without and with it
# are about equal on the default mix, and higher without on the weak mix and on few_expert. %BC is BC.
# The value-based methods get lessons 1-3's target rate, Polyak 0.1: with the package default 0.005 and gamma
# 0.99, value propagates with a time constant of 1 / (0.005 (1 - 0.99)) = 20,000 steps, so after a few thousand
# steps Q would be held far below its fixed point by the target's lag; at 0.1 the time constant is 1000 steps,
# 4 of them in the largest budget.
TARGET_TAU = 0.1
METHOD_SETTINGS: dict[str, dict[str, Any]] = {
    "bc": {"normalize_obs": False},
    "filtered_bc": {"normalize_obs": False, "top_fraction": TOP_FRACTION},
    **{m: {"target_tau": TARGET_TAU} for m in VALUE_BASED},
}
EVAL_SEED = 70_000
# The gap in CartPole return a claim counts (5% of the largest return, 500): "A beats B" fails when A cannot be this
# far ahead even at the edge of the seeds' spread (`claims.paired_verdict`).
RETURN_EFFECT = 25.0


@dataclass(frozen=True)
class Budget:
    """The budget curve: training steps at which every run is evaluated (the MLP methods at their batch of 256;
    the DT at its batch of 64 windows; the last of each is the budget the claims use), evaluation episodes, and
    (None: each method's default) a batch size for the MLP methods."""

    steps: tuple[int, ...]
    dt_steps: tuple[int, ...]
    eval_episodes: int
    batch_size: int | None = None

    def of(self, method: str) -> tuple[int, ...]:
        """The budgets of `method`'s curve."""
        return self.dt_steps if method == "dt" else self.steps


# Each budget doubles the last. The MLP methods up to 4000 steps: with a curve ending at 2000, IQL on the weak
# mix went 28, 31, 92, 436 over 250-2000 steps and naive DQN and CQL on few_expert still rose at 2000, while BC
# and CQL on the weak mix did better at 1000 than at 2000 (an earlier run of this lesson); the curve shows both.
# The DT up to 1000 steps: on every dataset its return was flat or falling after 250 (lesson 4's held-out loss
# was lowest before 600); a DT step costs several times an MLP step (64 windows of 10 steps through a
# transformer).
FULL = Budget(steps=(250, 500, 1000, 2000, 4000), dt_steps=(125, 250, 500, 1000), eval_episodes=20)
QUICK = Budget(steps=(20, 40), dt_steps=(10, 20), eval_episodes=3, batch_size=64)  # the pipeline, not verdicts


# ---------------------------------------------------------------------- data
def few_expert_dataset(seed: int = 0, expert_episodes: int = FEW_EXPERT_EPISODES,
                       poor_episodes: int = FEW_EXPERT_POOR_EPISODES, device: str | torch.device = "cpu"
                       ) -> OfflineDataset:
    """A few episodes of the collector's good heuristic alone (each 500 steps, return 500) among many of the
    weak mix (return ~35): the expert is 2% of the episodes and about a fifth of the transitions, so copying
    the data's average behaviour (BC) mostly copies the poor policy."""
    poor = collect(cartpole.ENV_ID, episodes=poor_episodes, random_fraction=0.7, seed=seed,
                   act_fn=cartpole.BEHAVIOURS["weak"]).episodes
    expert = collect(cartpole.ENV_ID, episodes=expert_episodes, policy="heuristic", seed=10_000 + seed).episodes
    rng = np.random.default_rng(seed)
    episodes = poor + expert
    episodes = [episodes[i] for i in rng.permutation(len(episodes))]  # the expert ones anywhere in the log
    env = gym.make(cartpole.ENV_ID)
    meta = {"env_id": cartpole.ENV_ID, "max_episode_steps": env.spec.max_episode_steps, "seed": seed,
            "behaviour_policy": f"{expert_episodes} heuristic-only episodes among {poor_episodes} of the weak mix"}
    ds = OfflineDataset.from_episodes(episodes, env.observation_space, env.action_space, device=device, metadata=meta)
    env.close()
    return ds


def make_dataset(name: str, seed: int, device: str | torch.device = "cpu") -> OfflineDataset:
    """One of DATASETS, collected with `seed` (seed k of every method trains on the same data).

    Collected once per process and (name, seed): the five methods of a seed run in one process under
    `--quick` (and workers=1), where collecting the data again for each would cost more than training.
    """
    if name not in DATASETS:
        raise ValueError(f"unknown dataset '{name}'; choose from {', '.join(DATASETS)}")
    return _collected(name, int(seed)).to(device)


@functools.lru_cache(maxsize=16)
def _collected(name: str, seed: int) -> OfflineDataset:
    if name == "default":
        return cartpole.dataset(seed=seed)
    if name == "weak":
        return cartpole.dataset(seed=seed, behaviour="weak")
    return few_expert_dataset(seed)


def data_facts(ds: OfflineDataset) -> dict[str, float]:
    """The behaviour's returns, and the share of transitions in episodes of return 500 (the expert's)."""
    facts = cartpole.dataset_facts(ds)
    ret = ds.episode_returns().cpu().numpy()
    lengths = ds.episode_lengths.cpu().numpy()
    top = ret >= 500
    facts["episodes_at_500"] = int(top.sum())
    facts["transitions_in_episodes_at_500"] = float(lengths[top].sum() / lengths.sum())
    return facts


# ---------------------------------------------------------------------- one run
def policy_path(cache_dir: str | Path, method: str, dataset: str, seed: int, step: int) -> Path:
    """Where `run_job` keeps the networks of a run at one budget of its curve (lesson 7 reads them back)."""
    return Path(cache_dir) / f"{method}_{dataset}_seed{seed}" / f"step{int(step)}.pt"


def save_policy(path: Path, agent: Any) -> None:
    """The agent's networks (no optimizer state, no target copies: what acting and the agent's own Q need)."""
    nets = {name: sd for name, sd in agent.state_dict()["nets"].items() if sd is not None and name != "q_target"}
    save_checkpoint(path, {"format": CHECKPOINT_FORMAT, "kind": "policy", "nets": nets})


def load_policy(path: str | Path, method: str, dataset: str, seed: int, quick: bool = False,
                device: str = "cpu", batch_size: int | None = None) -> Any:
    """The agent `run_job(method, dataset, seed, ...)` trained, as it was at the budget `path` holds: built as
    run_job builds it (same data, same settings), then given the saved networks."""
    return load_policy_into(path, build_agent(method, dataset, seed, quick=quick, device=device,
                                              batch_size=batch_size), device)


def load_policy_into(path: str | Path, agent: Any, device: str = "cpu") -> Any:
    """`agent` (built as the run that saved `path` built it) given the networks `save_policy` wrote there."""
    payload = load_checkpoint(path, map_location=device)
    if payload.get("kind") != "policy":
        raise ValueError(f"{path} is not a policy written by which_method.save_policy")
    for name, state in payload["nets"].items():
        getattr(agent, name).load_state_dict(state)
    return agent


def build_run(method: str, dataset: str, seed: int, quick: bool = False, device: str = "cpu",
              batch_size: int | None = None, settings: dict[str, Any] | None = None) -> tuple[Any, Any]:
    """The untrained agent of `run_job(method, dataset, seed, ...)` and its sampler, built by `runs.build` (seeded,
    then its algorithm's `make_agent` with its defaults and this lesson's settings, `METHOD_SETTINGS` or the DT's
    model, then its sampler) on `make_dataset(dataset, seed)`."""
    if method == "dt":
        fields = dict(DT_QUICK_SETTINGS if quick else DT_SETTINGS)
    else:
        fields = {**METHOD_SETTINGS.get(method, {}), **({} if batch_size is None else {"batch_size": int(batch_size)})}
    fields = {**fields, **(settings or {})}
    return runs.build(METHODS[method][0], make_dataset(dataset, seed, device=device), seed,
                      fields.pop("preset", None), fields, device=device)


def build_agent(method: str, dataset: str, seed: int, quick: bool = False, device: str = "cpu",
                batch_size: int | None = None, settings: dict[str, Any] | None = None) -> Any:
    """The untrained agent of `run_job(method, dataset, seed, ...)` (`build_run`'s, without its sampler)."""
    return build_run(method, dataset, seed, quick=quick, device=device, batch_size=batch_size, settings=settings)[0]


def run_job(method: str, dataset: str, seed: int, budgets: Sequence[int], eval_episodes: int,
            quick: bool = False, device: str = "cpu", batch_size: int | None = None,
            cache_dir: str | None = None, settings: dict[str, Any] | None = None,
            keep_policies: bool = False) -> dict[str, Any]:
    """Train `method` on `dataset` (collected with `seed`) up to the largest of `budgets`, evaluating it at
    every one of them; a plain, picklable result.

    Every method is built by its `make_agent` with its own defaults (what `offline-rl train ALGO` would use),
    but BC and %BC without observation normalization, the value-based methods with the target rate 0.1
    (`METHOD_SETTINGS`) and the DT acting by argmax;
    `batch_size`, when given, replaces the MLP methods' batch, and `settings` any config field; trained by the
    shared loop. One run gives the whole budget curve: no schedule of these agents depends on the total number of
    steps (the DT's warm-up is a fixed number of steps) and evaluating draws nothing from the training's random
    streams, so the return at budget b is the return of a run trained for b steps (tests/test_lesson6.py checks
    it). The evaluation episodes depend on (dataset, seed) only: the same for every method and budget. With
    `cache_dir`, the result is written there as JSON and a later call with the same arguments reads it back
    instead of training again (an interrupted lesson resumes); with `keep_policies` too, the networks at every
    budget are kept beside it (`policy_path`; lesson 7 evaluates them offline), and a result whose policies are
    missing is trained again.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method '{method}'; choose from {', '.join(METHODS)}")
    budgets = sorted({int(b) for b in budgets})
    if not budgets or budgets[0] < 1:
        raise ValueError(f"budgets must be positive step counts, got {budgets}")
    job = {"method": method, "dataset": dataset, "seed": int(seed), "budgets": budgets,
           "eval_episodes": int(eval_episodes), "quick": bool(quick), "device": str(device), "batch_size": batch_size,
           **({"settings": settings} if settings else {}),
           **({"method_settings": METHOD_SETTINGS[method]} if method in METHOD_SETTINGS else {}),
           **({"dt_settings": DT_QUICK_SETTINGS if quick else DT_SETTINGS} if method == "dt" else {})}
    if keep_policies and not cache_dir:
        raise ValueError("keep_policies needs a cache_dir to keep them in")
    cache = Path(cache_dir) / f"{method}_{dataset}_seed{seed}.json" if cache_dir else None
    kept = [policy_path(cache_dir, method, dataset, seed, b) for b in budgets] if keep_policies else []
    if cache is not None and cache.is_file() and all(p.is_file() for p in kept):
        saved = read_json(cache)
        if saved.get("job") == job:
            return {**saved["result"], "reused": True}
    configure_threads()
    agent, sampler = build_run(method, dataset, seed, quick=quick, device=device, batch_size=batch_size,
                               settings=settings)
    ds = make_dataset(dataset, seed, device=device)
    spec = DatasetSpec.from_dataset(ds)
    eval_at = {"steps": [], "final_return": [], "returns": [], "eval_seconds": []}

    def evaluate_at_budget(step: int, _means: dict[str, float]) -> None:
        if step in budgets:
            if keep_policies:
                save_policy(policy_path(cache_dir, method, dataset, seed, step), agent)
            ev = evaluate(agent.policy(), spec.make_env, episodes=eval_episodes, num_envs=min(eval_episodes, 10),
                          seed=EVAL_SEED + 1000 * seed + list(DATASETS).index(dataset))
            for k, v in (("steps", step), ("final_return", ev.mean), ("returns", ev.returns.tolist()),
                         ("eval_seconds", ev.seconds)):
                eval_at[k].append(v)

    t0 = time.perf_counter()
    res = train(agent, sampler, budgets[-1], seed=seed, log_every=math.gcd(*budgets), progress=False,
                on_log=evaluate_at_budget)
    seconds = time.perf_counter() - t0 - sum(eval_at["eval_seconds"])
    if eval_at["steps"] != budgets:
        raise RuntimeError(f"{method} on {dataset}: evaluated at steps {eval_at['steps']}, expected {budgets}")
    out = {"method": method, "dataset": dataset, "seed": seed, "steps": budgets[-1],
           "final_return": eval_at["final_return"][-1], "returns": eval_at["returns"][-1], "curve": eval_at,
           "train_seconds": seconds, "train_steps_per_s": res["train_steps_per_s"],
           "eval_seconds": eval_at["eval_seconds"][-1],
           "config": {k: v for k, v in dataclasses.asdict(agent.config).items()
                      if isinstance(v, (int, float, str, bool, type(None)))}}
    out["data"] = data_facts(ds)
    if method == "filtered_bc":  # what the filter kept
        kept = ds.top_episodes(TOP_FRACTION)
        out["kept"] = {"episodes": kept.n_episodes, "of_episodes": ds.n_episodes,
                       "return_mean": float(kept.episode_returns().double().mean())}
    if cache is not None:
        write_json(cache, {"job": job, "result": out})
    return out


def curves(runs: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """dataset -> method -> {"steps": budgets, "returns": (seeds, budgets) array}: the budget curves of `runs`
    (every run of a (dataset, method) must have the same budgets), seeds in increasing order."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for r in sorted(runs, key=lambda r: r["seed"]):
        c = out.setdefault(r["dataset"], {}).setdefault(r["method"], {"steps": r["curve"]["steps"], "returns": []})
        if c["steps"] != r["curve"]["steps"]:
            raise ValueError(f"{r['method']} on {r['dataset']}: seeds evaluated at different budgets")
        c["returns"].append(r["curve"]["final_return"])
    for by_method in out.values():
        for c in by_method.values():
            c["returns"] = np.asarray(c["returns"], dtype=np.float64)
    return out


# ---------------------------------------------------------------------- the statistics of the claims
def beats_paired(a: Sequence[float], b: Sequence[float]) -> tuple[bool, int]:
    """(a > b in every seed, in how many seeds a > b): seed k of both trained on the same data."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"paired comparison needs results for the same seeds, got {a.shape} and {b.shape}")
    wins = int((a > b).sum())
    return wins == a.size, wins


def beats_unpaired(a: Sequence[float], b: Sequence[float]) -> bool:
    """mean(a) - std(a) > mean(b) + std(b): the one-std bands over seeds do not overlap."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return bool(a.mean() - a.std() > b.mean() + b.std())


def aligned_budgets(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[tuple[int, int]]:
    """The budgets at which two budget curves (`curves`' entries) are compared: aligned from the largest down
    (each method's largest budget, then each halving of it), as many as the shorter curve has."""
    n = min(len(a["steps"]), len(b["steps"]))
    return list(zip(a["steps"][-n:], b["steps"][-n:]))


def beats_at_each_budget(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[bool]:
    """`beats_paired` at each pair of `aligned_budgets` of two budget curves, the smallest first: does a claim
    decided at the largest budgets hold at the smaller ones too?"""
    ra, rb = np.asarray(a["returns"]), np.asarray(b["returns"])
    n = len(aligned_budgets(a, b))
    return [beats_paired(ra[:, -n + i], rb[:, -n + i])[0] for i in range(n)]


# ---------------------------------------------------------------------- the pen record
PEN_RECORD = REPO_ROOT / "bench" / "results" / "pen_datasets.json"
PEN_LABELS = {"BC": "bc", "%BC": "filtered_bc", "IQL": "iql", "DT": "dt"}  # the record's names -> METHODS keys
PEN_EXPERT_SCORE = 100.0  # D4RL's normalization: 0 is the random policy's return, 100 the expert policy's


def read_pen_record(path: str | Path) -> dict[str, Any]:
    """BC, %BC, IQL and the DT on the three pen datasets, from `bench/results/pen_datasets.json` (written by
    bench/bench_pen_datasets.py: the same protocol in every cell of a dataset's row, seed S evaluated on the
    same episodes by every method).

    Returns {"path", "command", "protocol", "dt_protocol", "seeds", "top_fraction", "rows": {dataset id:
    {"scores": {method key: [final normalized score per seed]}, "data": {"normalized_mean",
    "top_normalized_mean", ...}}}}. Raises FileNotFoundError / ValueError naming what is wrong.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (bench/bench_pen_datasets.py writes it; or run the lesson "
                                "with --pen-from none)")
    rec = read_json(path)
    if not isinstance(rec, dict) or not isinstance(rec.get("summary"), dict) or "protocol" not in rec:
        raise ValueError(f"{path} is not the pen datasets record: expected {{'summary': {{dataset: {{method: "
                         "{'values': [...], ...}}}}, 'protocol': ..., 'data': ...}} (bench/bench_pen_datasets.py)")
    rows = {}
    for d, by_label in rec["summary"].items():
        scores = {}
        for label, cell in by_label.items():
            if label not in PEN_LABELS:
                raise ValueError(f"{path}: unknown method '{label}' on {d}; expected {', '.join(PEN_LABELS)}")
            if not isinstance(cell, dict) or not cell.get("values"):
                raise ValueError(f"{path}: {label} on {d} has no per-seed 'values'")
            scores[PEN_LABELS[label]] = [float(v) for v in cell["values"]]
        rows[d] = {"scores": scores, "data": (rec.get("data") or {}).get(d, {})}
    try:  # the repository's own record by its path in the repository, so no page names this machine's folders
        shown = path.resolve().relative_to(REPO_ROOT).as_posix()
    except ValueError:
        shown = str(path)
    return {"path": shown, "command": rec.get("command"), "protocol": rec["protocol"],
            "dt_protocol": rec.get("dt_protocol") or {}, "seeds": rec.get("seeds"),
            "top_fraction": rec.get("top_fraction"), "rows": rows}


def pen_budget_text(pen: Mapping[str, Any]) -> str:
    """Each method's training budget in the pen record, in words."""
    return (f"BC, %BC and IQL {pen['protocol'].get('steps')} iterations, the DT {pen['dt_protocol'].get('steps')} "
            "(by held-out loss)")


def pen_lines(pen: Mapping[str, Any] | None) -> list[str]:
    """What the lesson prints about the pen: where its numbers were read from, or plainly that none were read."""
    if pen is None:
        return ["No pen record read: the tables have no pen rows, the figure no pen panel, and no pen claim is "
                "made (nothing is trained on the pen here). To include them, run bench/bench_pen_datasets.py, then "
                "the lesson without --quick (it reads bench/results/pen_datasets.json), or pass --pen-from FILE."]
    lines = [f"pen numbers READ FROM {pen['path']} (not trained here): {pen_budget_text(pen)}; seeds "
             f"{pen['seeds']}, final normalized score; %BC keeps the best {pen['top_fraction']} of the episodes; "
             f"rerun with: {pen['command']}"]
    for d, row in pen["rows"].items():
        lvl = row["data"]
        lines.append(f"  {d:<26}" + "".join(f" {METHODS[m][1]} {mean_pm_std(v)} |" for m, v in row["scores"].items())
                     + (f" data mean {lvl['normalized_mean']:.1f}, best quarter {lvl['top_normalized_mean']:.1f}"
                        if lvl else ""))
    return lines


# ---------------------------------------------------------------------- the tables and the figures
def pen_name(dataset_id: str) -> str:
    """'dapg/pen/mixed-v0' -> 'pen_mixed' (claim-name friendly)."""
    return "pen_" + dataset_id.split("/")[-1].split("-")[0]


def all_rows(results: Mapping[str, Mapping[str, Sequence[float]]], pen: Mapping[str, Any] | None
             ) -> dict[str, tuple[dict[str, Sequence[float]], bool]]:
    """Every dataset of the lesson: name -> (method -> values per seed, paired?). CartPole's seeds are paired (seed
    k of every method trained on the data collected with seed k); the pen record's share one dataset, so its
    comparisons use `beats_unpaired`."""
    rows = {f"CartPole {d}": (dict(by_method), True) for d, by_method in results.items()}
    if pen is not None:
        rows.update({pen_name(d): (row["scores"], False) for d, row in pen["rows"].items()})
    return rows


def beats(a: Sequence[float], b: Sequence[float], paired: bool) -> bool:
    """The row's statistic: higher in every seed (paired) or beyond the one-std bands (unpaired)."""
    return beats_paired(a, b)[0] if paired else beats_unpaired(a, b)


def table_rows(results: Mapping[str, Mapping[str, Sequence[float]]], facts: Mapping[str, Mapping[str, float]],
               pen: Mapping[str, Any] | None = None) -> tuple[list[str], list[list[str]]]:
    """The lesson's table as (headers, rows): one row per dataset, the data's behaviour, then mean ± std over
    seeds for every method (what `LessonReport.table` shows)."""
    headers = ["dataset", "data: mean (best)"] + [label for _, label in METHODS.values()]
    rows = []
    for name, by_method in results.items():
        f = facts[name]
        rows.append([f"CartPole {name}", f"{f['behaviour_return_mean']:.1f} ({f['behaviour_return_max']:.0f})"]
                    + [mean_pm_std(by_method[m]) if m in by_method else "—" for m in METHODS])
    for d, row in (pen or {}).get("rows", {}).items():
        lvl = row["data"]
        rows.append([f"pen {d.split('/')[-1]} (normalized, read from the record)",
                     f"{lvl['normalized_mean']:.1f} (best quarter {lvl['top_normalized_mean']:.1f})" if lvl else "—"]
                    + [mean_pm_std(row["scores"][m]) if m in row["scores"] else "not run (discrete actions only)"
                       if m in ("naive_dqn", "cql") else "—" for m in METHODS])
    return headers, rows


def table_markdown(results: Mapping[str, Mapping[str, Sequence[float]]], facts: Mapping[str, Mapping[str, float]],
                   pen: Mapping[str, Any] | None = None) -> str:
    """`table_rows` as a markdown table (the lesson's table.md)."""
    return markdown_table(*table_rows(results, facts, pen))


def which_method_rows(results: Mapping[str, Mapping[str, Sequence[float]]], pen: Mapping[str, Any] | None = None
                      ) -> tuple[list[str], list[list[str]]]:
    """The take-away's "which method when" table, from the measured rows: per dataset, the method with the highest
    mean (mean ± std over seeds) and whether it beats every other by the row's statistic; the methods it does not
    separate from itself (a tie, or a spread too wide to tell: listed with their mean ± std, never as "not
    beaten"); and which methods beat BC and %BC."""
    headers = ["dataset", "highest mean", "beats every other", "not separated from it", "beat BC", "beat %BC"]
    out = []
    for name, (scores, paired) in all_rows(results, pen).items():
        label = lambda ms: ", ".join(METHODS[m][1] for m in ms) or "none"  # noqa: E731
        leader = max(scores, key=lambda m: float(np.mean(scores[m])))
        unseparated = [m for m in scores if m != leader and not beats(scores[leader], scores[m], paired)]
        beat = {base: [m for m in scores if m != base and beats(scores[m], scores[base], paired)]
                for base in IMITATION if base in scores}
        out.append([name, f"{METHODS[leader][1]} {mean_pm_std(scores[leader])}", "no" if unseparated else "yes",
                    ", ".join(f"{METHODS[m][1]} {mean_pm_std(scores[m])}" for m in unseparated) or "none"]
                   + [label(beat.get(base, [])) for base in IMITATION])
    return headers, out


def _method_bars(ax, groups: Mapping[str, Mapping[str, Sequence[float]]], levels: Mapping[str, Mapping[str, float]]
                 ) -> None:
    """Grouped bars: a group per dataset, a bar per method at its mean, a dot per seed, each group's data levels
    as short horizontal lines (dotted: the data's mean; dashed: the second level)."""
    n = len(METHODS)
    width = 0.8 / n
    for d, (name, by_method) in enumerate(groups.items()):
        for j, m in enumerate(METHODS):
            v = np.asarray(by_method.get(m, []), dtype=np.float64)
            if v.size == 0:
                continue
            x = d + (j - (n - 1) / 2) * width
            ax.bar(x, v.mean(), width * 0.9, color=COLORS[m], alpha=0.35, label=METHODS[m][1] if d == 0 else None)
            ax.scatter(np.full(v.size, x), v, color=COLORS[m], s=14, edgecolor="k", linewidth=0.4, zorder=3)
        for k, (label, y) in enumerate(levels[name].items()):
            ax.hlines(y, d - 0.45, d + 0.45, colors="k", linestyles=":" if k == 0 else "--", lw=1.0 if k == 0 else 0.8,
                      label=label if d == 0 else None)
    ax.set_xticks(range(len(groups)))
    ax.grid(axis="y", alpha=0.3)


def plot_comparison(results: Mapping[str, Mapping[str, Sequence[float]]], facts: Mapping[str, Mapping[str, float]],
                    pen: Mapping[str, Any] | None, path: str | Path, budgets: Budget | None = None) -> Path:
    """Left: CartPole return per dataset and method at the largest budget (a point per seed, a bar at the mean);
    right: the pen's three datasets, when `pen` has them (without them there is no pen panel: `pen_lines` says
    so in text, not as an empty axis). One colour per method in both panels."""
    from offline_rl import plotting  # here: see cartpole.plot_q_curves (workers import this module)

    has_pen = pen is not None and bool(pen["rows"])
    fig, axes = plotting.new_figure(ncols=2 if has_pen else 1, width=5.6, height=4.4)
    ax = axes[0] if has_pen else axes
    _method_bars(ax, results, {d: {"the data's mean return": facts[d]["behaviour_return_mean"],
                                   "the data's best episode": facts[d]["behaviour_return_max"]} for d in results})
    ax.scatter([], [], color="gray", s=14, edgecolor="k", linewidth=0.4, label="one seed")
    ax.set_xticklabels([f"CartPole\n{name}" for name in results], fontsize=8)
    ax.set_ylim(0, 520)
    ax.set_ylabel("episode return (CartPole, max 500)")
    budget = (f"\nBC to IQL {budgets.steps[-1]} steps, the DT {budgets.dt_steps[-1]}" if budgets is not None else "")
    ax.set_title(f"CartPole: same data and evaluation episodes{budget}", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=4)
    if not has_pen:
        return plotting.save(fig, path)
    ax = axes[1]
    names = {d.split("/")[-1]: row for d, row in pen["rows"].items()}
    _method_bars(ax, {n: row["scores"] for n, row in names.items()},
                 {n: {"the data's mean episode": row["data"]["normalized_mean"],
                      "its best quarter": row["data"]["top_normalized_mean"]} if row["data"] else {}
                  for n, row in names.items()})
    ax.axhline(PEN_EXPERT_SCORE, color="dimgray", lw=0.8, ls="-.", label="expert reference (100)")
    ax.set_xticklabels(list(names), fontsize=8)
    ax.set_xlabel("no naive DQN or CQL on the pen: discrete actions only", fontsize=7, color="dimgray")
    ax.set_title(f"Adroit pen, read from the record:\n{pen_budget_text(pen)}", fontsize=9)
    ax.set_ylabel("D4RL-normalized score (x100)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3)
    return plotting.save(fig, path)


def plot_budget_curves(curves_by_dataset: Mapping[str, Mapping[str, Mapping[str, Any]]],
                       facts: Mapping[str, Mapping[str, float]], path: str | Path) -> Path:
    """One panel per CartPole dataset: each method's return against its training steps (mean over seeds, a band
    of +- one std clipped to CartPole's 0-500), the data's mean and best episode as lines."""
    from offline_rl import plotting

    fig, axes = plotting.new_figure(ncols=len(curves_by_dataset), width=4.2, height=3.8)
    for ax, (d, by_method) in zip(np.atleast_1d(axes), curves_by_dataset.items()):
        for m in METHODS:
            if m not in by_method:
                continue
            x, y = np.asarray(by_method[m]["steps"]), np.asarray(by_method[m]["returns"])
            mean, std = y.mean(axis=0), y.std(axis=0)
            ax.plot(x, mean, "o-", color=COLORS[m], ms=3, label=METHODS[m][1])
            ax.fill_between(x, np.clip(mean - std, 0, 500), np.clip(mean + std, 0, 500), color=COLORS[m], alpha=0.12)
        ax.axhline(facts[d]["behaviour_return_mean"], color="k", ls=":", lw=1.0, label="data's mean")
        ax.axhline(facts[d]["behaviour_return_max"], color="k", ls="--", lw=0.8, label="data's best")
        ax.set_xscale("log", base=2)
        ticks = sorted({x for c in by_method.values() for x in c["steps"]})
        ax.set_xticks(ticks, [str(t) for t in ticks], fontsize=7)
        ax.minorticks_off()
        ax.set_ylim(0, 520)
        ax.set_xlabel("training steps (DT: 64 windows a step; the others 256 transitions)", fontsize=7)
        ax.set_ylabel("return (mean +- std over seeds)")
        ax.set_title(f"CartPole {d}", fontsize=9)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[-1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))  # beside: no data
    return plotting.save(fig, path)
