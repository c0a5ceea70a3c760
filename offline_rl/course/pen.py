"""Lesson 5's experiment code (the Adroit pen), shared with `bench/bench_iql_pen.py`.

A run here *is* the documented command `offline-rl train ALGO --dataset D ...` (`train_run` calls
`offline_rl.runs.train_run`, which the command calls too, so a lesson, the benchmark and a user typing the
command train exactly the same thing).
`train_run` is a module-level job for `offline_rl.parallel.run_parallel`: seeds spread over the cores.

What the lesson measures on mixed-quality data, each from a finished run folder:
- `record_row`: the numbers of one run (final normalized score, best evaluation, time) for the record
  `bench/results/pen_mixed.json` (`write_record` / `read_record`);
- `advantage_weights_on_data`: IQL's advantage weights w = min(exp(beta (min_i Qtarget_i(s, a) - V(s))), 100)
  on every transition of the data; `weight_split`, how much of the actor's total weight the episodes of the
  best quarter (by episode return) receive; `weights_at_betas`, the same for other betas with one critic;
- `value_references`: what Q should approach on the data (discounted returns), to read the loss curves.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from offline_rl import pen_standins, runs
from offline_rl.course.claims import mean_std
from offline_rl.data import OfflineDataset
from offline_rl.evaluation import normalized_score
from offline_rl.runs import RunConfig

HUMAN_ID = "D4RL/pen/human-v2"        # the reference tutorial's data (downloadable when online)
# The local stand-in sets (not public Minari datasets), rebuilt by offline_rl.pen_standins (`dataset build-pen`):
MIXED_ID = pen_standins.MIXED_ID    # 25 expert + 75 medium episodes, shuffled
EXPERT_ID = pen_standins.EXPERT_ID  # 25 expert episodes, the size of pen-human
SWITCH_ID = pen_standins.SWITCH_ID  # every episode alternates expert and medium segments
TUTORIAL_SCORE = 1872.69               # the tutorial's result: a raw return over 200-step episodes
# The tutorial's protocol: 50k iterations, 20 evaluation episodes every 1,000, 100 final episodes.
PROTOCOL: dict[str, int] = {"steps": 50_000, "eval_every": 1000, "eval_episodes": 20, "final_episodes": 100}
# The beta x expectile sweep (the reference tutorial's advice: tune these two), at a shorter budget. The
# pen's rewards are not rescaled, so Q reaches thousands and the advantages spread over tens (lesson 5 prints
# their std): beta 1, 3 and 10 all turn the weights into the same 0-or-100 switch. The sweep spans the regimes
# instead: beta 0.03 (graded weights, almost none clipped), 0.3 (about a quarter clipped), the tutorial's 3.
SWEEP_BETAS: tuple[float, ...] = (0.03, 0.3, 3.0)
# Betas at which lesson 5 re-weights the data with one trained critic (no training: beta only enters L_pi).
WEIGHT_BETAS: tuple[float, ...] = (0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
SWEEP_EXPECTILES: tuple[float, ...] = (0.7, 0.9)
SWEEP_PROTOCOL: dict[str, int] = {"steps": 10_000, "eval_every": 0, "eval_episodes": 20, "final_episodes": 100}
# The DT on the pen: preset small (embedding 64, 2 layers: a third of the default's cost), 700 steps: the median
# over the three pen sets of the step where its loss on held-out episodes was lowest (bench/bench_pen_datasets.py,
# bench/results/pen_datasets.json's dt_protocol; tests/test_lesson5.py checks that the two agree).
DT_PRESET, DT_STEPS = "small", 700
TOP_FRACTION = 0.25  # the "best quarter" of the episodes by return (mixed-v0: 25 of its 100 are the expert's)
# The smallest gap in normalized score a claim about two methods counts (lessons 5 and 6): "A does not beat B"
# holds only when the seed spreads rule out A leading by this much; otherwise the claim is not resolved.
SCORE_EFFECT = 10.0

ROW_KEYS = ("algo", "preset", "overrides", "seed", "final_normalized_score", "final_return_mean",
            "best_eval_normalized", "train_seconds", "steps")


# ---------------------------------------------------------------------- one run = one `offline-rl train`
def run_config(algo: str, dataset: str, out: str | os.PathLike, seed: int = 0, preset: str | None = None,
               minari_path: str | os.PathLike | None = None, steps: int = PROTOCOL["steps"],
               eval_every: int = PROTOCOL["eval_every"], eval_episodes: int = PROTOCOL["eval_episodes"],
               final_episodes: int = PROTOCOL["final_episodes"], overrides: dict[str, Any] | None = None,
               device: str = "cpu", checkpoint_every: int = 5000, holdout: float = 0.0) -> RunConfig:
    """One run of the lesson (what `train_run` trains; `.argv()` is the `offline-rl train` command of it)."""
    return RunConfig(algo, dataset, out=str(out), steps=steps, seed=seed, preset=preset, overrides=overrides or {},
                     minari_path=minari_path, eval_every=eval_every, eval_episodes=eval_episodes,
                     final_episodes=final_episodes, device=device, checkpoint_every=min(checkpoint_every, steps),
                     holdout=holdout)


def train_argv(*args: Any, **kwargs: Any) -> list[str]:
    """The `offline-rl train` arguments of one run (`run_config(...).argv()`: what the record shows)."""
    return run_config(*args, **kwargs).argv()


def _same_run(run_args: dict, argv_args: dict) -> bool:
    keys = ("dataset", "preset", "steps", "seed", "eval_every", "eval_episodes", "final_episodes")
    return (all(run_args.get(k) == argv_args.get(k) for k in keys)
            and run_args.get("holdout", 0.0) == argv_args.get("holdout", 0.0))  # older run.json: none held out


def train_run(algo: str, dataset: str, out: str, seed: int = 0, preset: str | None = None,
              minari_path: str | None = None, steps: int = PROTOCOL["steps"], eval_every: int = PROTOCOL["eval_every"],
              eval_episodes: int = PROTOCOL["eval_episodes"], final_episodes: int = PROTOCOL["final_episodes"],
              overrides: dict[str, Any] | None = None, device: str = "cpu", reuse: bool = True,
              holdout: float = 0.0) -> dict[str, Any]:
    """Train one run (`offline_rl.runs.train_run`, what `offline-rl train` runs) into `out` and return its
    `record_row`.

    With `reuse`, a folder that already holds this run's summary.json (same dataset, preset, steps, seed,
    evaluation protocol and config overrides) is not retrained, and one that holds a checkpoint of it is
    resumed (`runs.resume`, which ends with the parameters of an uninterrupted run); anything else is
    overwritten. A module-level function, so `run_parallel` can run it in a worker process.
    """
    out_path = Path(out)
    config = run_config(algo, dataset, out, seed, preset, minari_path, steps, eval_every, eval_episodes,
                        final_episodes, overrides, device, holdout=holdout)
    config.overwrite = True
    wanted = {"dataset": dataset, "preset": preset, "steps": steps, "seed": seed, "eval_every": eval_every,
              "eval_episodes": eval_episodes, "final_episodes": final_episodes, "holdout": holdout}
    summary, run_file = out_path / "summary.json", out_path / "run.json"
    done = False
    if reuse and summary.exists():
        s = json.loads(summary.read_text())
        done = _same_run(s.get("run_args", {}), wanted) and _overrides_hold(s.get("config", {}), overrides)
    t0 = time.perf_counter()
    if not done:
        resumable = False
        if reuse and run_file.exists() and (out_path / "checkpoint.pt").exists():
            r = json.loads(run_file.read_text())
            resumable = _same_run(r.get("args", {}), wanted) and _overrides_hold(r.get("config", {}), overrides)
        try:
            result = runs.resume(out_path, device=device) if resumable else runs.train_run(config)
        except Exception as e:  # noqa: BLE001 - after summary.json only the curves' PNG is left to write
            s = json.loads(summary.read_text()) if summary.exists() else {}
            if not (s and _same_run(s.get("run_args", {}), wanted) and _overrides_hold(s.get("config", {}), overrides)):
                raise
            print(f"warning: {out_path}: the run finished (summary.json written) but then raised "
                  f"{type(e).__name__}: {e}")
        else:
            if not result.ok:
                raise RuntimeError(f"offline-rl {' '.join(config.argv())} diverged: {result.diverged}")
        (out_path / "wall.json").write_text(json.dumps({"wall_seconds": time.perf_counter() - t0,
                                                        "load_average": os.getloadavg()}))
    return record_row(out_path, algo, preset, overrides)


def _overrides_hold(config: dict, overrides: dict | None) -> bool:
    def same(a, b):
        return list(a) == list(b) if isinstance(a, (list, tuple)) else a == b

    return all(k in config and same(config[k], v) for k, v in (overrides or {}).items())


def record_row(run_dir: str | os.PathLike, algo: str, preset: str | None = None,
               overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """One run of the record, read from its folder's summary.json (never typed in)."""
    run_dir = Path(run_dir)
    s = json.loads((run_dir / "summary.json").read_text())
    evals = s["curves"].get("eval_normalized_mean") or []
    wall_file = run_dir / "wall.json"
    row = {"algo": algo, "preset": preset, "overrides": dict(overrides or {}), "seed": s["seed"],
           "final_normalized_score": s["final_normalized_score"], "final_return_mean": s["final_return_mean"],
           "best_eval_normalized": max(evals) if evals else None, "train_seconds": s["train_seconds"],
           "steps": s["steps"],
           # beyond the record's required fields:
           "final_return_std": s["final_return_std"], "final_normalized_std": s.get("final_normalized_std"),
           "final_episodes": s["final_episodes"], "max_episode_steps": s["max_episode_steps"],
           "train_steps_per_s": s["train_steps_per_s"], "eval_episodes_per_s": s["eval_episodes_per_s"],
           "q_mean_final": (s["curves"]["metrics"].get("q_mean") or [None])[-1],
           "wall_seconds": json.loads(wall_file.read_text())["wall_seconds"] if wall_file.exists() else None,
           "dir": str(run_dir)}
    if s.get("holdout"):  # trained with episodes held out (`train --holdout`): the split and the lowest loss
        row["holdout"] = {k: v for k, v in s["holdout"].items() if k != "heldout_episodes"}
        curves = s["curves"]["metrics"]
        row["heldout_curve"] = {"steps": s["curves"]["steps"],
                                **{k: v for k, v in curves.items() if k.startswith(("heldout_", "loss"))}}
    return row


def load_agent(run_dir: str | os.PathLike, device: str = "cpu"):
    """The trained agent of a run folder (and its DatasetSpec): what `offline-rl evaluate` loads."""
    agent, spec, _ = runs.load_run(run_dir, device)
    return agent, spec


# ---------------------------------------------------------------------- which data
NO_DATA_MESSAGE = (
    f"{HUMAN_ID} is not available here (no network, and not in the local Minari folder) and no local pen "
    "dataset was found.\n"
    f"- Online: `minari download {HUMAN_ID}` (or just run the lesson online: it downloads it), then "
    "`offline-rl lesson 5`.\n"
    f"- Offline: point --minari-path (or MINARI_DATASETS_PATH) at a folder of Minari datasets that holds {MIXED_ID} "
    f"(mixed quality: the lesson's main experiment) or {EXPERT_ID}, e.g.\n"
    "  offline-rl lesson 5 --minari-path DIR\n"
    f"  offline-rl lesson 5 --dataset {EXPERT_ID} --minari-path DIR\n"
    "- Or build the local sets from the DAPG expert's weights (in the package; a minute): `offline-rl dataset "
    "build-pen --out DIR`, then `offline-rl lesson 5 --minari-path DIR`.\n"
    "- Or run `offline-rl lesson 5 --quick`, which generates tiny noise data (the pipeline, not the scores).")


def choose_dataset(dataset: str | None, minari_path: str | os.PathLike | None, quick: bool,
                   seed: int = 0, device: str | torch.device = "cpu", build: bool = True,
                   cache_dir: str | os.PathLike | None = None
                   ) -> tuple[OfflineDataset, str, str | None, str] | None:
    """Lesson 5's data: (dataset, its id, the Minari folder to read it from, why it was chosen), or None.

    In order: `dataset` when given; the tutorial's D4RL/pen/human-v2 (local, or downloaded when online);
    `dapg/pen/mixed-v0`, then `dapg/pen/expert-25ep-v0`, in the local folder (`minari_path` or
    $MINARI_DATASETS_PATH); with `build`, mixed-v0 (and expert-25ep-v0, the expert's level) from the stand-in
    cache (`cache_dir`, default `pen_standins.default_cache_dir()`), built there from the packaged expert weights
    when missing (a stand-in id given with `dataset` and not found is built there too); without `build`, with
    `quick`, tiny noise data generated into a temporary folder; else None.
    """
    from offline_rl.data import DatasetNotFoundError

    path = str(minari_path) if minari_path else None
    if dataset is not None:
        try:
            return OfflineDataset.from_minari(dataset, minari_path=path, device=device), dataset, path, \
                "given with --dataset"
        except DatasetNotFoundError:
            if not build or dataset not in pen_standins.STANDIN_SETS:
                raise
        cache = pen_standins.ensure_standin(dataset, cache_dir)
        return OfflineDataset.from_minari(dataset, minari_path=cache, download=False, device=device), dataset, \
            str(cache), "given with --dataset; not in the Minari folder: the local stand-in, built into the cache"
    try:
        return OfflineDataset.from_minari(HUMAN_ID, minari_path=path, device=device), HUMAN_ID, path, \
            "the tutorial's dataset"
    except DatasetNotFoundError:
        pass
    for local_id, why in ((MIXED_ID, f"{HUMAN_ID} absent; the local mixed-quality set"),
                          (EXPERT_ID, f"{HUMAN_ID} and {MIXED_ID} absent; the local expert stand-in")):
        try:
            return OfflineDataset.from_minari(local_id, minari_path=path, download=False, device=device), \
                local_id, path, why
        except DatasetNotFoundError:
            pass
    if build:
        cache = pen_standins.ensure_standin(MIXED_ID, cache_dir)
        pen_standins.ensure_standin(EXPERT_ID, cache_dir)  # the expert's level, beside it (`report_scores`)
        return OfflineDataset.from_minari(MIXED_ID, minari_path=cache, download=False, device=device), MIXED_ID, \
            str(cache), (f"{HUMAN_ID} and the local sets absent; the local stand-in, built from the DAPG expert's "
                         "weights into the cache")
    if not quick:
        return None
    import tempfile

    from offline_rl.collect import make_tiny_pen_dataset

    tmp = tempfile.mkdtemp(prefix="lesson5_minari_")
    tiny = "tiny/pen/noise-v0"
    make_tiny_pen_dataset(tiny, tmp, episodes=8, steps=25, seed=seed)
    return OfflineDataset.from_minari(tiny, minari_path=tmp, device=device), tiny, tmp, \
        f"generated on the fly (--quick, {HUMAN_ID} not available)"


# ---------------------------------------------------------------------- reading the data
def top_episodes(ds: OfflineDataset, top_fraction: float = TOP_FRACTION) -> tuple[np.ndarray, np.ndarray, float]:
    """The best `top_fraction` of the episodes by return: (episode mask (E,), transition mask (N,), threshold).

    The data carries no label of which policy recorded an episode; the return is what we can see. In
    mixed-v0 the two policies overlap (an expert episode can drop the pen, a medium one can succeed), so
    the best quarter by return is mostly, not only, the expert's.
    """
    if not 0.0 < top_fraction < 1.0:  # the best part against *the rest*: a rest must be left
        raise ValueError(f"top_fraction must be in (0, 1), got {top_fraction}")
    kept, threshold = ds.top_episode_mask(top_fraction)  # the rule filtered BC uses (ties at the threshold kept)
    return kept.cpu().numpy(), kept[ds.episode_ids].cpu().numpy(), threshold


def normalized(returns: np.ndarray | float, ds_or_spec: Any) -> np.ndarray:
    """D4RL-normalized score (x100) with the data's reference scores."""
    meta = ds_or_spec.metadata if hasattr(ds_or_spec, "metadata") else vars(ds_or_spec)
    return normalized_score(returns, meta["ref_min_score"], meta["ref_max_score"])


def value_references(ds: OfflineDataset, gamma: float = 0.99) -> dict[str, float]:
    """What Q(s, a) of the data's own behaviour is, on average over the data, at discount `gamma`.

    - `mc_mean`: the discounted return to the episode's end, sum_k gamma^k r_{t+k} (a 100-step episode);
    - `bootstrapped_mean`: the same plus the tail the TD target adds past the time limit (pen episodes are
      *truncated*, never terminated, so r + gamma V(s') keeps bootstrapping): the episode's last-10-step mean
      reward continued for ever, gamma^(T-t) r_last / (1 - gamma). Q of a policy as good as the data's
      should end between the two; an upper expectile of it (tau > 0.5) above.
    """
    g = ds.discounted_returns(gamma).double().cpu().numpy()
    lengths = ds.episode_lengths.cpu().numpy()
    starts = ds.episode_starts.cpu().numpy()
    r = ds.rewards.double().cpu().numpy()
    tail = np.zeros_like(g)
    for s, n in zip(starts, lengths):  # one pass per episode (100 episodes), vectorised inside
        r_last = r[s + max(0, n - 10): s + n].mean()
        steps_left = n - np.arange(n)  # T - t
        tail[s: s + n] = gamma ** steps_left * r_last / (1.0 - gamma)
    return {"mc_mean": float(g.mean()), "mc_max": float(g.max()), "bootstrapped_mean": float((g + tail).mean()),
            "reward_mean": float(r.mean())}


@torch.no_grad()
def advantage_weights_on_data(agent: Any, ds: OfflineDataset, chunk: int = 8192) -> dict[str, np.ndarray]:
    """IQL's advantage A = min_i Qtarget_i(s, a) - V(s) and weight w = min(exp(beta A), max_weight) on every
    transition of the data, computed by the agent's own networks (`q_target`, `v`, `normalizer`) and the
    same `advantage_weights` its actor loss uses."""
    from offline_rl.algos.iql_losses import advantage_weights

    c = agent.config
    adv = []
    for i in range(0, len(ds), chunk):
        obs = agent.normalizer(ds.observations[i:i + chunk].to(agent.device))
        act = (ds.actions[i:i + chunk].to(agent.device) - agent.action_loc) / agent.action_scale
        adv.append(agent.q_target(obs, act).min(0).values - agent.v(obs).squeeze(-1))
    a = torch.cat(adv)
    w = advantage_weights(a, c.beta, c.max_weight)
    return {"advantage": a.cpu().numpy(), "weight": w.cpu().numpy()}


def weight_split(weight: np.ndarray, top: np.ndarray, max_weight: float) -> dict[str, float]:
    """How the actor's weights fall on the best quarter (`top`, a transition mask) and on the rest."""
    weight, top = np.asarray(weight, dtype=np.float64), np.asarray(top, dtype=bool)
    total = weight.sum()
    return {"top_fraction_of_data": float(top.mean()),
            "top_weight_share": float(weight[top].sum() / total) if total > 0 else float("nan"),
            "top_weight_mean": float(weight[top].mean()), "rest_weight_mean": float(weight[~top].mean()),
            "top_weight_median": float(np.median(weight[top])), "rest_weight_median": float(np.median(weight[~top])),
            "clipped_fraction": float((weight >= max_weight).mean())}


def weights_at_betas(advantage: np.ndarray, top: np.ndarray, betas: Sequence[float] = WEIGHT_BETAS,
                     max_weight: float = 100.0) -> dict[float, dict[str, float]]:
    """What beta alone does with one critic's advantages: for each beta, `weight_split` plus the fraction of
    weights that are a switch (clipped at `max_weight` or below 1e-2) and the effective sample size
    (sum w)^2 / sum w^2 as a fraction of the data (1: every transition counts the same, as in BC)."""
    from offline_rl.algos.iql_losses import advantage_weights

    a = torch.as_tensor(np.asarray(advantage, dtype=np.float32))
    out = {}
    for beta in betas:
        w = advantage_weights(a, beta, max_weight).double().numpy()
        s = weight_split(w, top, max_weight)
        s["switch_fraction"] = float(((w >= max_weight) | (w <= 1e-2)).mean())
        s["effective_sample_fraction"] = float(w.sum() ** 2 / (w ** 2).sum() / len(w)) if w.any() else 0.0
        out[float(beta)] = s
    return out


def weight_stats_of_run(run_dir: str | os.PathLike, ds: OfflineDataset,
                        top_fraction: float = TOP_FRACTION) -> dict[str, float]:
    """`weight_split` of a finished IQL run folder on the data `ds` it was trained on."""
    agent, _ = load_agent(run_dir)
    _, top, _ = top_episodes(ds, top_fraction)
    return weight_split(advantage_weights_on_data(agent, ds)["weight"], top, agent.config.max_weight)


# ---------------------------------------------------------------------- the record (bench/results/pen_mixed.json)
def dataset_facts(ds: OfflineDataset, top_fraction: float = TOP_FRACTION) -> dict[str, Any]:
    """What identifies the data (so a record is never mixed with runs on other data) and its levels."""
    ret = ds.episode_returns().double().cpu().numpy()
    ep_top, _, threshold = top_episodes(ds, top_fraction)
    return {"dataset_id": ds.metadata.get("dataset_id"), "episodes": int(ds.n_episodes), "steps": len(ds),
            "return_mean": float(ret.mean()), "normalized_mean": float(normalized(ret.mean(), ds)),
            "top_fraction": top_fraction, "top_threshold_return": threshold,
            "top_normalized_mean": float(normalized(ret[ep_top].mean(), ds)),
            "rest_normalized_mean": float(normalized(ret[~ep_top].mean(), ds))}


def write_record(path: str | os.PathLike, dataset: str, protocol: dict, rows: Sequence[dict], command: str,
                 **extra: Any) -> Path:
    """Write the record: {"dataset", "protocol", "runs": [...], "versions", "command", ...extra}."""
    from offline_rl.utils import versions, write_record

    for r in rows:
        missing = [k for k in ROW_KEYS if k not in r]
        if missing:
            raise ValueError(f"record row {r.get('dir')} lacks {', '.join(missing)}")
    path = Path(path)
    write_record(path, {"dataset": dataset, "protocol": dict(protocol), "runs": list(rows), **extra,
                      "versions": versions(), "command": command})
    return path


def read_record(path: str | os.PathLike) -> dict[str, Any]:
    """Read a record written by `write_record`, with a clear error when it is not one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no record at {path}; write it with `python bench/bench_iql_pen.py --mixed` "
                                "or run the lesson without --from")
    rec = json.loads(path.read_text())
    if not isinstance(rec, dict) or "runs" not in rec or "protocol" not in rec:
        raise ValueError(f"{path} is not a pen record (it needs 'dataset', 'protocol' and 'runs')")
    return rec


def select(rows: Sequence[dict], algo: str, overrides: dict | None = None, steps: int | None = None) -> list[dict]:
    """The rows of one setting (algorithm, config overrides, budget), sorted by seed, one per seed."""
    out = {}
    for r in rows:
        if r["algo"] == algo and (r.get("overrides") or {}) == (overrides or {}) and (steps is None
                                                                                     or r["steps"] == steps):
            out[r["seed"]] = r
    return [out[s] for s in sorted(out)]


def merge_seeds(here: Sequence[dict], record_rows: Sequence[dict], algo: str, overrides: dict | None, steps: int,
                joins: bool) -> tuple[list[dict], list[int]]:
    """The seeds of one setting (algorithm, config overrides) at `steps` iterations, for a table over seeds:
    the rows trained `here` when they ran the table's protocol (`joins`), plus the record's rows of the seeds
    not trained here. Returns (the rows sorted by seed, the seeds read from the record)."""
    mine = {r["seed"]: r for r in select(here, algo, overrides, steps=steps)} if joins else {}
    read = []
    for r in select(record_rows, algo, overrides, steps=steps):
        if r["seed"] not in mine:
            mine[r["seed"]] = r
            read.append(r["seed"])
    return [mine[s] for s in sorted(mine)], read


def select_all(rows: Sequence[dict], algo: str, steps: int | None = None) -> list[dict]:
    """Every row of `algo` (any config overrides, any seed) at `steps`."""
    return [r for r in rows if r["algo"] == algo and (steps is None or r["steps"] == steps)]


def sweep_grid(rows: Sequence[dict], steps: int | None) -> dict[tuple[float, float], dict[str, Any]]:
    """The sweep's IQL rows by (beta, expectile): scores over seeds and the best quarter's weight share."""
    grid = {}
    for tau in SWEEP_EXPECTILES:
        for beta in SWEEP_BETAS:
            rs = select(rows, "iql", {"beta": beta, "expectile": tau}, steps=steps)
            if not rs:
                continue
            scores = [r["final_normalized_score"] for r in rs]
            shares = [r["top_weight_share"] for r in rs if r.get("top_weight_share") is not None]
            mu, sd = mean_std(scores)
            grid[(beta, tau)] = {"scores": scores, "mean": mu, "std": sd, "seeds": [r["seed"] for r in rs],
                                 "top_weight_share": mean_std(shares)[0] if shares else None}
    return grid


__all__ = ["HUMAN_ID", "MIXED_ID", "EXPERT_ID", "SWITCH_ID", "TUTORIAL_SCORE", "PROTOCOL", "SWEEP_PROTOCOL",
           "SWEEP_BETAS", "SWEEP_EXPECTILES", "WEIGHT_BETAS", "TOP_FRACTION", "NO_DATA_MESSAGE", "choose_dataset",
           "train_argv", "train_run", "record_row", "load_agent", "top_episodes", "normalized", "value_references",
           "advantage_weights_on_data", "weight_split", "weights_at_betas", "weight_stats_of_run", "dataset_facts",
           "write_record", "read_record", "select", "merge_seeds", "select_all", "sweep_grid", "mean_std"]
