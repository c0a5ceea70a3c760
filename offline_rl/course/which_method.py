"""Lesson 6's experiment: BC, naive DQN, CQL, IQL and the Decision Transformer on the same data.

- `make_dataset(name, seed)`: the three CartPole datasets (the default mix, a weak mix, and a few expert
  episodes among poor ones);
- `run_job(method, dataset, seed, ...)`: one (method, dataset, seed) run, trained with the package's agents and
  shared loop, evaluated on episodes that depend only on (dataset, seed), so every method of a seed faces the
  same start states. A module-level function, so `offline_rl.parallel.run_parallel` can run it in workers;
- `beats_paired` / `beats_unpaired`: the two statistics the lesson's claims use;
- `read_pen_record(path)` / `pen_lines`: BC, IQL and DT on `dapg/pen/mixed-v0`, from the record
  `bench/bench_iql_pen.py` writes (the pen protocol costs far more than this lesson's budget), and what the
  lesson says about them (or that no record was given);
- `table_rows` (`table_markdown`) and `plot_comparison`: the lesson's one table and one figure.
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

from offline_rl import algos
from offline_rl.collect import collect
from offline_rl.course import cartpole, markdown_table
from offline_rl.course.claims import mean_pm_std
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.evaluation import evaluate
from offline_rl.training import train
from offline_rl.utils import configure_threads, read_json, seed_everything, write_json

# Method key -> (the `offline-rl train` algorithm, its label). Keys are claim-name friendly.
METHODS: dict[str, tuple[str, str]] = {
    "bc": ("bc", "BC"),
    "naive_dqn": ("naive-dqn", "naive DQN"),
    "cql": ("cql", "CQL"),
    "iql": ("iql", "IQL"),
    "dt": ("dt", "DT"),
}
VALUE_BASED = ("naive_dqn", "cql", "iql")
DATASETS: dict[str, str] = {
    "default": "the default mix (lessons 1-3): 100 episodes, 70% random actions, 30% the good heuristic",
    "weak": "a weak mix: 100 episodes, 70% random actions, 30% a poor heuristic that ignores the pole's velocity",
    "few_expert": "a few expert episodes among poor ones: 4 episodes of the good heuristic alone (return 500) "
                  "among 200 episodes of the weak mix",
}
FEW_EXPERT_EPISODES, FEW_EXPERT_POOR_EPISODES = 4, 200
# Per-method settings: each algorithm's own defaults, plus, for the DT, the CartPole-sized model of
# lesson 4 with a context of 10 steps (CartPole's state is Markov; 10 halves the cost of 20).
DT_SETTINGS = {"preset": "small", "context": 10}
# BC is the baseline every claim is against, so it gets its stronger setting here: without observation
# normalization (every agent's default is with it). Measured on these datasets, seeds 0-2, 2000 steps
# (bench/bench_bc_normalization.py, bench/results/bc_normalization.json): the mean returns without and with it
# are about equal on the default mix, and higher without on the weak mix and on few_expert.
METHOD_SETTINGS: dict[str, dict[str, Any]] = {"bc": {"normalize_obs": False}}
DT_QUICK_SETTINGS = {"preset": "tiny"}
EVAL_SEED = 70_000


@dataclass(frozen=True)
class Budget:
    """Training steps (the MLP methods at their batch of 256; the DT at its batch of 64 windows), evaluation
    episodes, and (None: each method's default) a batch size for the MLP methods."""

    steps: int
    dt_steps: int
    eval_episodes: int
    batch_size: int | None = None


# 2000 steps: at 1000 (bench/results/lesson6_budget_1000_steps_summary.json), IQL was still far from converged
# on the weak and few-expert data, so the comparison measured how fast a method learns. The DT's 500 steps take
# about as much compute as IQL's 2000 (each DT step reads 64 windows of 10 steps through a transformer).
FULL = Budget(steps=2000, dt_steps=500, eval_episodes=20)
QUICK = Budget(steps=40, dt_steps=20, eval_episodes=3, batch_size=64)  # the pipeline, not the verdicts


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
def run_job(method: str, dataset: str, seed: int, steps: int, dt_steps: int, eval_episodes: int,
            quick: bool = False, device: str = "cpu", batch_size: int | None = None,
            cache_dir: str | None = None, settings: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train `method` on `dataset` (collected with `seed`) and evaluate it; a plain, picklable result.

    Every method is built by its `make_agent` with its own defaults (what `offline-rl train ALGO` would use),
    but BC without observation normalization (`METHOD_SETTINGS`); `batch_size`, when given, replaces the MLP
    methods' batch, and `settings` any config field; trained by the shared loop; the evaluation
    episodes depend on (dataset, seed) only. With `cache_dir`, the result is written there as JSON and a later
    call with the same arguments reads it back instead of training again (an interrupted lesson resumes).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method '{method}'; choose from {', '.join(METHODS)}")
    job = {"method": method, "dataset": dataset, "seed": int(seed), "steps": int(steps), "dt_steps": int(dt_steps),
           "eval_episodes": int(eval_episodes), "quick": bool(quick), "device": str(device), "batch_size": batch_size,
           **({"settings": settings} if settings else {}),
           **({"method_settings": METHOD_SETTINGS[method]} if method in METHOD_SETTINGS else {})}
    cache = Path(cache_dir) / f"{method}_{dataset}_seed{seed}.json" if cache_dir else None
    if cache is not None and cache.is_file():
        saved = read_json(cache)
        if saved.get("job") == job:
            return {**saved["result"], "reused": True}
    configure_threads()
    seed_everything(seed)
    ds = make_dataset(dataset, seed, device=device)
    spec = DatasetSpec.from_dataset(ds)
    algo, _ = METHODS[method]
    module = algos.get_algo(algo)
    n_steps = dt_steps if method == "dt" else steps
    if method == "dt":
        fields = dict(DT_QUICK_SETTINGS if quick else DT_SETTINGS)
    else:
        fields = {**METHOD_SETTINGS.get(method, {}), **({} if batch_size is None else {"batch_size": int(batch_size)})}
    agent = module.make_agent(spec, device=device, dataset=ds, **{**fields, **(settings or {})})
    sampler = algos.sampler_for(module, ds.to(agent.device), agent, seed)
    t0 = time.perf_counter()
    res = train(agent, sampler, n_steps, seed=seed, log_every=max(n_steps // 10, 1), progress=False)
    seconds = time.perf_counter() - t0
    ev = evaluate(agent.policy(), spec.make_env, episodes=eval_episodes, num_envs=min(eval_episodes, 10),
                  seed=EVAL_SEED + 1000 * seed + list(DATASETS).index(dataset))
    out = {"method": method, "dataset": dataset, "seed": seed, "steps": n_steps,
           "final_return": ev.mean, "returns": ev.returns.tolist(), "train_seconds": seconds,
           "train_steps_per_s": res["train_steps_per_s"], "eval_seconds": ev.seconds,
           "config": {k: v for k, v in dataclasses.asdict(agent.config).items()
                      if isinstance(v, (int, float, str, bool, type(None)))}}
    out["data"] = data_facts(ds)
    if cache is not None:
        write_json(cache, {"job": job, "result": out})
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


# ---------------------------------------------------------------------- the pen record
PEN_METHODS = ("bc", "iql", "dt")


def read_pen_record(path: str | Path) -> dict[str, Any]:
    """BC, IQL and DT on the pen from `bench/results/pen_mixed.json` (written by bench/bench_iql_pen.py).

    Keeps the runs without overrides (the sweep's runs carry theirs, e.g. beta or expectile) that did not
    fail, one setting per algorithm: the "tutorial" preset where there is one, and of that the runs with the
    most training steps. Returns {"dataset", "path", "scores": {method: [normalized per seed]}, "returns",
    "seeds", "presets", "steps", "skipped_failed", "protocol", "command"}.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--from {path}: no such file (bench/bench_iql_pen.py writes it; or run the lesson "
                                "without --from)")
    rec = read_json(path)
    if not isinstance(rec, dict) or not isinstance(rec.get("runs"), list):
        raise ValueError(f"{path} is not a pen record: expected {{'dataset': ..., 'runs': [{{'algo', 'seed', "
                         "'final_normalized_score', ...}}]}}")
    groups: dict[str, dict[tuple[str, int], list[dict]]] = {}
    failed = 0
    for i, run in enumerate(rec["runs"]):
        if not isinstance(run, dict) or "algo" not in run or "seed" not in run:
            raise ValueError(f"{path}: run {i} lacks algo or seed")
        if run.get("failed") is not None:
            failed += 1
            continue
        if "final_normalized_score" not in run:
            raise ValueError(f"{path}: run {i} ({run['algo']}, seed {run['seed']}) lacks final_normalized_score")
        if run["algo"] not in PEN_METHODS or run.get("overrides"):
            continue
        key = (str(run.get("preset")), int(run.get("steps") or 0))
        groups.setdefault(run["algo"], {}).setdefault(key, []).append(run)
    out: dict[str, Any] = {"dataset": rec.get("dataset"), "path": str(path), "scores": {}, "returns": {},
                           "seeds": {}, "presets": {}, "steps": {}, "skipped_failed": failed,
                           "protocol": rec.get("protocol"), "command": rec.get("command")}
    for algo, settings in groups.items():
        tutorial = [k for k in settings if k[0] == "tutorial"]
        preset, steps = max(tutorial or settings, key=lambda k: (k[1], len(settings[k])))
        runs = sorted(settings[(preset, steps)], key=lambda r: r["seed"])
        out["scores"][algo] = [float(r["final_normalized_score"]) for r in runs]
        out["returns"][algo] = [float(r.get("final_return_mean", math.nan)) for r in runs]
        out["seeds"][algo] = [int(r["seed"]) for r in runs]
        out["presets"][algo] = None if preset == "None" else preset
        out["steps"][algo] = steps
    return out


def pen_lines(pen: Mapping[str, Any] | None) -> list[str]:
    """What the lesson prints about the pen: where its numbers were read from, or plainly that none were given."""
    if pen is None:
        return ["No pen record given: the table has no pen row, the figure no pen panel, and no pen claim is "
                "made (nothing is trained on the pen here). To include them, run bench/bench_iql_pen.py, then "
                "`offline-rl lesson 6 --from bench/results/pen_mixed.json`."]
    steps = lambda m: f"{pen['steps'][m]} steps" if pen["steps"].get(m) else "steps not recorded"  # noqa: E731
    lines = [f"pen numbers READ FROM {pen['path']} (not trained here): dataset {pen['dataset']}, protocol "
             f"{pen['protocol']}; rerun with: {pen['command']}"]
    for m in PEN_METHODS:
        if m in pen["scores"]:
            lines.append(f"  {METHODS[m][1]:4s} preset {pen['presets'][m]}, {steps(m)}: normalized "
                         f"{mean_pm_std(pen['scores'][m])} (seeds {pen['seeds'][m]})")
        else:
            lines.append(f"  {METHODS[m][1]:4s} not in the record")
    if pen["skipped_failed"]:
        lines.append(f"  ({pen['skipped_failed']} failed runs in the record were skipped)")
    return lines


# ---------------------------------------------------------------------- the table and the figure
def table_rows(results: Mapping[str, Mapping[str, Sequence[float]]], facts: Mapping[str, Mapping[str, float]],
               pen: Mapping[str, Any] | None = None) -> tuple[list[str], list[list[str]]]:
    """The lesson's table as (headers, rows): one row per dataset, the data's behaviour, then mean ± std over
    seeds for every method (what `LessonReport.table` shows)."""
    headers = ["dataset", "data: mean return (best)"] + [label for _, label in METHODS.values()]
    rows = []
    for name, by_method in results.items():
        f = facts[name]
        rows.append([f"CartPole {name}", f"{f['behaviour_return_mean']:.1f} ({f['behaviour_return_max']:.0f})"]
                    + [mean_pm_std(by_method[m]) if m in by_method else "—" for m in METHODS])
    if pen is not None:
        rows.append([f"pen {pen.get('dataset')} (normalized, read from the record)", "—"]
                    + [mean_pm_std(pen["scores"][m]) if m in pen["scores"] else "not run (no discrete actions)"
                       if m in ("naive_dqn", "cql") else "—" for m in METHODS])
    return headers, rows


def table_markdown(results: Mapping[str, Mapping[str, Sequence[float]]], facts: Mapping[str, Mapping[str, float]],
                   pen: Mapping[str, Any] | None = None) -> str:
    """`table_rows` as a markdown table (the lesson's table.md)."""
    return markdown_table(*table_rows(results, facts, pen))


def plot_comparison(results: Mapping[str, Mapping[str, Sequence[float]]], facts: Mapping[str, Mapping[str, float]],
                    pen: Mapping[str, Any] | None, path: str | Path) -> Path:
    """Left: CartPole return per dataset and method (a point per seed, a bar at the mean); right: the pen, when
    `pen` has scores (without them there is no pen panel: `pen_lines` says so in text, not as an empty axis)."""
    from offline_rl import plotting

    has_pen = pen is not None and bool(pen["scores"])
    fig, axes = plotting.new_figure(ncols=2 if has_pen else 1, width=5.2, height=4.2)
    ax = axes[0] if has_pen else axes
    n = len(METHODS)
    width = 0.8 / n
    for d, (name, by_method) in enumerate(results.items()):
        for j, m in enumerate(METHODS):
            x = d + (j - (n - 1) / 2) * width
            v = np.asarray(by_method.get(m, []), dtype=np.float64)
            if v.size == 0:
                continue
            ax.bar(x, v.mean(), width * 0.9, color=f"C{j}", alpha=0.35,
                   label=f"{METHODS[m][1]} (mean)" if d == 0 else None)
            ax.scatter(np.full(v.size, x), v, color=f"C{j}", s=14, edgecolor="k", linewidth=0.4, zorder=3)
        f = facts[name]
        ax.hlines(f["behaviour_return_mean"], d - 0.45, d + 0.45, colors="k", linestyles=":",
                  label="the data's mean return" if d == 0 else None)
        ax.hlines(f["behaviour_return_max"], d - 0.45, d + 0.45, colors="k", linestyles="--", lw=0.8,
                  label="the data's best episode" if d == 0 else None)
    ax.scatter([], [], color="gray", s=14, edgecolor="k", linewidth=0.4, label="one seed")
    ax.set_xticks(range(len(results)))
    ax.set_xticklabels([f"CartPole\n{name}" for name in results], fontsize=8)
    ax.set_ylim(0, 520)
    ax.set_ylabel("episode return (CartPole, max 500)")
    ax.set_title("Same data, five methods")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=4)
    if not has_pen:
        return plotting.save(fig, path)
    ax = axes[1]
    for j, m in enumerate(METHODS):
        if m not in pen["scores"]:
            continue
        v = np.asarray(pen["scores"][m], dtype=np.float64)
        ax.bar(j, v.mean(), 0.7, color=f"C{j}", alpha=0.35)
        ax.scatter(np.full(v.size, j), v, color=f"C{j}", s=14, edgecolor="k", linewidth=0.4, zorder=3)
    for j, m in enumerate(METHODS):
        note = ("discrete\nactions only" if m in ("naive_dqn", "cql")
                else "not in\nthe record" if m not in pen["scores"] else None)
        if note:
            ax.text(j, 0.02, note, transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=7,
                    color="dimgray")
    ax.set_xticks(range(n))
    ax.set_xlim(-0.6, n - 0.4)
    ax.set_xticklabels([label for _, label in METHODS.values()], fontsize=8)
    ax.set_title(f"Adroit pen {pen.get('dataset')} (read from the bench record)", fontsize=9)
    ax.set_xlabel("method")
    ax.set_ylabel("D4RL-normalized score (x100)")
    ax.grid(axis="y", alpha=0.3)
    return plotting.save(fig, path)
