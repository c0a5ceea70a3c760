"""docs/config_and_metrics.md: every algorithm's config fields and the metrics each `train_step` returns.

The fields are read from the algorithms' source by `offline_rl.config_source` (what `offline-rl train ALGO
--help` prints, without torch); the metric names from one step of each agent on tiny data (this module imports
torch). Regenerate the page with `python -m offline_rl.algos.config_fields`.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from offline_rl import algos
from offline_rl.collect import collect_dataset
from offline_rl.config_source import config_classes, presets
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.utils import seed_everything


def _cell(text: str) -> str:
    """Text for a markdown table cell: a `|` inside it would end the cell."""
    return text.replace("|", "\\|")


def markdown_tables() -> str:
    """docs/config_and_metrics.md's config part: one table per algorithm's config dataclass."""
    out = []
    for algo in algos.ALGOS:
        for cls in config_classes(algo):
            rel = "/".join(cls.module.split(".")) + ".py"
            out += [f"### `{algo}`: `{cls.name}` ([{rel}](../{rel}))", "", cls.doc, "",
                    "| field | default | what it is |", "|---|---|---|"]
            for f in cls.fields:
                default = f"`{f.default}`" if f.default is not None else "from the data"
                out.append(f"| `{f.name}` | {default} | {_cell(f.comment)} |")
            found = presets(cls.module)
            if found:
                out += ["", "Presets (`--preset NAME`): " + "; ".join(f"`{k}`: `{v}`" for k, v in found.items())]
            out.append("")
    return "\n".join(out)


# ---------------------------------------------------------------------- metric names (these build agents: torch)
# What each metric that a train_step returns means; docs_page() says which one lacks a line here.
METRIC_MEANINGS: dict[str, str] = {
    "loss": "the loss minimized (CQL: `loss_td + cql_alpha * loss_cql`)",
    "loss_td": "TD loss: mean of (Q(s, a) - y)^2, y = r + gamma * (1 - terminal) * max_a' Q_target(s', a')",
    "loss_cql": "CQL penalty: mean of logsumexp_a Q(s, a) - Q(s, a_data)",
    "loss_v": "IQL's expectile loss of V(s) against Q_target(s, a) at the data's actions",
    "loss_q": "IQL's TD loss of Q(s, a) towards r + gamma * (1 - terminal) * V(s')",
    "loss_pi": "IQL's advantage-weighted policy loss: -mean of min(exp(beta * A), max_weight) * log pi(a | s)",
    "loss_bc": "behavioral cloning: cross-entropy (discrete), Gaussian negative log-likelihood or MSE (continuous)",
    "loss_action": "the Decision Transformer's action loss over the context (cross-entropy or MSE)",
    "q_mean": "mean of Q(s, a) at the data's actions",
    "q_data_max": "largest Q(s, a) at the data's actions in the batch (what `--max-abs-q` watches)",
    "q_max": "largest Q(s, a) over every action of the batch's states (discrete actions: DQN, CQL, discrete "
             "IQL); what `--max-abs-q` watches too",
    "q_min": "smallest Q(s, a) over every action of the batch's states (what `--max-abs-q` watches too)",
    "v_mean": "mean of V(s): max_a Q(s, a) in DQN and CQL, the learned expectile network in IQL",
    "adv_mean": "mean of the data's advantage A = Q(s, a_data) - V(s)",
    "weight_mean": "mean of IQL's advantage weights min(exp(beta * A), max_weight)",
    "action_mse": "BC (continuous): mean squared error of the policy's mean action against the data's",
    "action_accuracy": "BC and DT (discrete): how often the predicted (argmax) action is the data's action",
    "grad_norm": "DT: the global gradient norm before clipping at `grad_clip`",
}


def _tiny_datasets() -> dict:
    """A few CartPole episodes and a few made-up continuous ones (3-d states, 1-d actions in [-1, 1])."""
    rng = np.random.default_rng(0)
    steps = 12
    episodes = [{"observations": rng.normal(size=(steps + 1, 3)).astype(np.float32),
                 "actions": rng.uniform(-1, 1, (steps, 1)).astype(np.float32),
                 "rewards": rng.normal(size=steps).astype(np.float32), "terminations": np.zeros(steps, bool),
                 "truncations": np.arange(steps) == steps - 1} for _ in range(3)]
    continuous = OfflineDataset.from_episodes(episodes, gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
                                              gym.spaces.Box(-1, 1, (1,), np.float32))
    return {"discrete": collect_dataset("CartPole-v1", episodes=3, seed=0), "continuous": continuous}


def metric_names() -> dict[str, dict[str, list[str]]]:
    """{algorithm: {action space: the metrics its train_step returns}}, from one step of each agent on tiny
    data (imports torch and builds the agents; the action spaces an algorithm refuses are left out)."""
    out: dict[str, dict[str, list[str]]] = {}
    for kind, ds in _tiny_datasets().items():
        spec = DatasetSpec.from_dataset(ds)
        for algo, module in algos.ALGOS.items():
            seed_everything(0)
            try:
                small = {"preset": "tiny"} if algo == "dt" else {}  # the names, not the model, matter here
                agent = module.make_agent(spec, dataset=ds, batch_size=8, **small)
            except ValueError:  # e.g. DQN and CQL on continuous actions
                continue
            sampler = algos.sampler_for(module, ds, agent, 0)
            out.setdefault(algo, {})[kind] = list(agent.train_step(sampler.sample()))
    return out


DOCS_PAGE = Path(__file__).resolve().parents[2] / "docs" / "config_and_metrics.md"


def docs_page() -> str:
    """docs/config_and_metrics.md: the metric names (a table of which algorithm logs which) and every config
    field. Regenerate it with `python -m offline_rl.algos.config_fields`; tests/test_config_fields.py checks
    that it is current."""
    names = metric_names()
    columns = [(algo, kind) for algo in names for kind in names[algo]]
    metrics = list(dict.fromkeys(m for algo in names.values() for ms in algo.values() for m in ms))
    missing = [m for m in metrics if m not in METRIC_MEANINGS]
    if missing:
        raise ValueError(f"metric(s) {', '.join(missing)} have no line in METRIC_MEANINGS "
                         f"({Path(__file__).name}): say what they mean there")
    short = {"discrete": "disc.", "continuous": "cont."}
    lines = ["# Config fields and metric names", "",
             "Generated by `python -m offline_rl.algos.config_fields` from the algorithms' source (the defaults and "
             "comments as written in their config dataclasses); `offline-rl train ALGO --help` shows the same "
             "fields. Change a field with `--set FIELD=VALUE`; a preset with `--preset NAME`.", "",
             "## Metrics", "",
             "What each `train_step` returns: the loop logs the mean of each over a log window, in `RUN/metrics.csv` "
             "(with `step` and the evaluation columns `eval_episodes`, `eval_return_mean`, `eval_return_std`, "
             "`eval_normalized_mean` where the data has reference scores), in `summary.json`'s `curves`, and with "
             "`--tensorboard` in `RUN/tb/` (`train/NAME`, `eval/...`, `final/...`).", "",
             "| metric | " + " | ".join(f"`{a}` {short[k]}" for a, k in columns) + " | meaning |",
             "|---|" + "---|" * len(columns) + "---|"]
    for m in metrics:
        marks = " | ".join("x" if m in names[a][k] else "" for a, k in columns)
        lines.append(f"| `{m}` | {marks} | {_cell(METRIC_MEANINGS[m])} |")
    lines += ["", "## Config fields", "", markdown_tables()]
    return "\n".join(lines).rstrip() + "\n"


__all__ = ["DOCS_PAGE", "METRIC_MEANINGS", "docs_page", "markdown_tables", "metric_names"]


if __name__ == "__main__":  # python -m offline_rl.algos.config_fields: rewrite docs/config_and_metrics.md
    DOCS_PAGE.write_text(docs_page())
    print(f"wrote {DOCS_PAGE}")
