"""Lesson 5's own readings of the pen data (its experiment's runs are `offline_rl.recorded_runs`, the protocol
`offline_rl.pen_protocol`, the best quarter's weights `offline_rl.best_episodes`, all shared with the pen
benchmarks in bench/):

- `choose_dataset`: which pen data the lesson runs on (the tutorial's, a local set, the stand-in cache, or tiny
  noise data under --quick), and `NO_DATA_MESSAGE` when there is none;
- `value_references`: what Q should approach on the data (discounted returns), to read the loss curves;
- `weights_at_betas`: what beta alone does with one trained critic's advantages (beta only enters L_pi).
"""

from __future__ import annotations

import os
import tempfile
from typing import Sequence

import numpy as np
import torch

from offline_rl import pen_standins
from offline_rl.algos.iql_losses import advantage_weights
from offline_rl.best_episodes import weight_split
from offline_rl.collect import make_tiny_pen_dataset
from offline_rl.data import DatasetNotFoundError, OfflineDataset
from offline_rl.pen_protocol import EXPERT_ID, HUMAN_ID, MIXED_ID, WEIGHT_BETAS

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
    tmp = tempfile.mkdtemp(prefix="lesson5_minari_")
    tiny = "tiny/pen/noise-v0"
    make_tiny_pen_dataset(tiny, tmp, episodes=8, steps=25, seed=seed)
    return OfflineDataset.from_minari(tiny, minari_path=tmp, device=device), tiny, tmp, \
        f"generated on the fly (--quick, {HUMAN_ID} not available)"


# ---------------------------------------------------------------------- reading the data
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


def weights_at_betas(advantage: np.ndarray, top: np.ndarray, betas: Sequence[float] = WEIGHT_BETAS,
                     max_weight: float = 100.0) -> dict[float, dict[str, float]]:
    """What beta alone does with one critic's advantages: for each beta, `weight_split` plus the fraction of
    weights that are a switch (clipped at `max_weight` or below 1e-2) and the effective sample size
    (sum w)^2 / sum w^2 as a fraction of the data (1: every transition counts the same, as in BC)."""
    a = torch.as_tensor(np.asarray(advantage, dtype=np.float32))
    out = {}
    for beta in betas:
        w = advantage_weights(a, beta, max_weight).double().numpy()
        s = weight_split(w, top, max_weight)
        s["switch_fraction"] = float(((w >= max_weight) | (w <= 1e-2)).mean())
        s["effective_sample_fraction"] = float(w.sum() ** 2 / (w ** 2).sum() / len(w)) if w.any() else 0.0
        out[float(beta)] = s
    return out


__all__ = ["NO_DATA_MESSAGE", "choose_dataset", "value_references", "weights_at_betas"]
