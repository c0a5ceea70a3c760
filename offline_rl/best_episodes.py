"""A dataset's best episodes by return, and how much of IQL's actor weight they receive (lesson 5's readings of
the pen data, and the pen benchmarks' `bench/bench_iql_pen.py`, `bench_pen_datasets.py`, `bench_pen_sweep.py`).

- `top_episodes`: the best `TOP_FRACTION` of the episodes by return (the rule filtered BC uses);
- `dataset_facts`: what identifies the data in a record (so a record is never mixed with runs on other data) and
  its levels, the best quarter's and the rest's, as D4RL-normalized scores (`normalized`);
- `advantage_weights_on_data`: IQL's advantage weights w = min(exp(beta (min_i Qtarget_i(s, a) - V(s))), 100) on
  every transition of the data; `weight_split`, how much of the actor's total weight the best quarter's episodes
  receive; `weight_stats_of_run`, the same for a finished run folder.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from offline_rl.algos.iql_losses import advantage_weights
from offline_rl.data import OfflineDataset
from offline_rl.evaluation import normalized_score
from offline_rl.pen_protocol import TOP_FRACTION
from offline_rl.recorded_runs import load_agent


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


@torch.no_grad()
def advantage_weights_on_data(agent: Any, ds: OfflineDataset, chunk: int = 8192) -> dict[str, np.ndarray]:
    """IQL's advantage A = min_i Qtarget_i(s, a) - V(s) and weight w = min(exp(beta A), max_weight) on every
    transition of the data, computed by the agent's own networks (`q_target`, `v`, `normalizer`) and the
    same `advantage_weights` its actor loss uses."""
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


def weight_stats_of_run(run_dir: str | os.PathLike, ds: OfflineDataset,
                        top_fraction: float = TOP_FRACTION) -> dict[str, float]:
    """`weight_split` of a finished IQL run folder on the data `ds` it was trained on."""
    agent, _ = load_agent(run_dir)
    _, top, _ = top_episodes(ds, top_fraction)
    return weight_split(advantage_weights_on_data(agent, ds)["weight"], top, agent.config.max_weight)


def dataset_facts(ds: OfflineDataset, top_fraction: float = TOP_FRACTION) -> dict[str, Any]:
    """What identifies the data (so a record is never mixed with runs on other data) and its levels."""
    ret = ds.episode_returns().double().cpu().numpy()
    ep_top, _, threshold = top_episodes(ds, top_fraction)
    return {"dataset_id": ds.metadata.get("dataset_id"), "episodes": int(ds.n_episodes), "steps": len(ds),
            "return_mean": float(ret.mean()), "normalized_mean": float(normalized(ret.mean(), ds)),
            "top_fraction": top_fraction, "top_threshold_return": threshold,
            "top_normalized_mean": float(normalized(ret[ep_top].mean(), ds)),
            "rest_normalized_mean": float(normalized(ret[~ep_top].mean(), ds))}


__all__ = ["advantage_weights_on_data", "dataset_facts", "normalized", "top_episodes", "weight_split",
           "weight_stats_of_run"]
