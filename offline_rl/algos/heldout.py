"""An agent's own losses on episodes it never trained on: `heldout_metrics(dataset)`, what `offline-rl train ALGO
--holdout F` logs every `--log-every` steps (and `offline_rl.training.KeepLowestHeldout` keeps the lowest of).

Each loss term `loss_k` of the agent's own `losses(batch)` is a mean over the batch of one number per
transition, l_k(s, a, r, s'), computed with the agent's own targets (naive DQN's r + gamma (1 - d) max_a' Q(s', a'),
CQL's with its target network, IQL's r + gamma (1 - d) V(s'), ...). Over a held-out dataset D_h of N transitions
cut into batches B_1, ..., B_m of at most `batch_size`,

    heldout_loss_k = (1 / N) sum_(s,a,r,s') in D_h  l_k(s, a, r, s') = sum_j |B_j| * mean_(B_j) l_k / N,

the same loss the agent trains on, on data it never fitted. The names are the training metric's with `heldout_`
in front (`heldout_loss_td` beside `loss_td`), so the run's figure draws each above its training curve.

The measurement changes nothing: no gradient (torch.no_grad), every network in eval mode (no dropout) and given
back in the mode it was in, no random number drawn (the training RNG and the samplers' generators are
untouched), and the parameters unchanged. It runs the uncompiled `losses`, so `--compile` does not recompile for
the last, smaller batch.

(The agent-free proxies of lesson 7, `offline_rl.ope.proxies`, measure other things: `heldout_td_error` the
TD error of the agent's Q against its *policy's* action at s', Q(s', pi(s')), whatever target the agent trains
with.)
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn as nn

from offline_rl.data import OfflineDataset

HELDOUT_BATCH_SIZE = 1024  # transitions per forward pass: a fixed size, whatever the agent's training batch
DEFAULT_HELDOUT_KEY = "heldout_loss_action"  # the Decision Transformer's (an agent without `heldout_key`)


def agent_modules(agent: Any) -> list[nn.Module]:
    """Every torch module the agent holds as an attribute (its networks, target networks and normalizer)."""
    return [m for m in vars(agent).values() if isinstance(m, nn.Module)]


def heldout_losses(agent: Any, dataset: OfflineDataset, batch_size: int = HELDOUT_BATCH_SIZE) -> dict[str, float]:
    """{"heldout_loss_k": mean over every transition of `dataset` of the agent's loss term `loss_k`} for each
    `loss_*` entry of `agent.losses(batch)` (see the module docstring: batches of `batch_size`, each weighted by
    its size, summed in float64), under torch.no_grad() with the agent's modules in eval mode, restored after.
    """
    if len(dataset) == 0:
        raise ValueError("heldout_losses: the held-out dataset has no transitions")
    if int(batch_size) < 1:
        raise ValueError(f"heldout_losses: batch_size must be at least 1, got {batch_size}")
    data = dataset.to(agent.device)
    modules = agent_modules(agent)
    was_training = [m.training for m in modules]
    sums: dict[str, torch.Tensor] = {}
    try:
        for m in modules:
            m.eval()
        with torch.no_grad():
            for start in range(0, len(data), batch_size):  # one forward pass per batch of transitions
                idx = torch.arange(start, min(start + batch_size, len(data)), device=data.rewards.device)
                terms = {k: v for k, v in agent.losses(data.batch(idx)).items() if k.startswith("loss_")}
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + v.double() * len(idx)
    finally:
        for m, mode in zip(modules, was_training):
            m.train(mode)
    return {f"heldout_{k}": float(total) / len(data) for k, total in sums.items()}


def heldout_key(agent: Any) -> str:
    """The held-out metric the agent is early-stopped on (`agent.heldout_key`; default `heldout_loss_action`)."""
    return getattr(agent, "heldout_key", DEFAULT_HELDOUT_KEY)


__all__ = ["DEFAULT_HELDOUT_KEY", "HELDOUT_BATCH_SIZE", "agent_modules", "heldout_key", "heldout_losses"]
