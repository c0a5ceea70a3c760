"""A held-out loss for every algorithm of `offline-rl train` (`agent.heldout_metrics`, offline_rl.algos.heldout):
each agent's own losses, with its own targets, on episodes it never trained on, equal to the loss computed by
hand; measuring changes no parameter, no RNG state and no train/eval mode; and `train ALGO --holdout 0.2` logs
them and names the lowest of the agent's `heldout_key` in summary.json."""

from __future__ import annotations

import copy
import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from offline_rl import algos, runs
from offline_rl.algos.heldout import HELDOUT_BATCH_SIZE, agent_modules, heldout_key, heldout_losses
from offline_rl.cli import build_parser, main
from offline_rl.collect import collect
from offline_rl.data import DatasetSpec, OfflineDataset, write_minari
from offline_rl.ope.proxies import heldout_td_error
from offline_rl.runs import RunConfig

DISCRETE_ID, CONTINUOUS_ID = "tiny/heldout-cartpole-v0", "tiny/heldout-pendulum-v0"
TOL = dict(rel=1e-5, abs=1e-6)  # float32 forward passes against float64 sums: round-off, on any CPU's kernels


def _pendulum_episodes(n: int, steps: int, seed: int) -> list[dict[str, np.ndarray]]:
    """Pendulum episodes under uniform random actions in its box [-2, 2] (truncated at `steps`)."""
    env = gym.make("Pendulum-v1", max_episode_steps=steps)
    env.action_space.seed(seed)
    episodes = []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        rows, actions, rewards, terms, truncs = [obs], [], [], [], []
        done = False
        while not done:
            a = env.action_space.sample()
            obs, r, term, trunc, _ = env.step(a)
            rows.append(obs), actions.append(a), rewards.append(r), terms.append(term), truncs.append(trunc)
            done = term or trunc
        episodes.append({"observations": np.array(rows), "actions": np.array(actions), "rewards": np.array(rewards),
                         "terminations": np.array(terms), "truncations": np.array(truncs)})
    return episodes


@pytest.fixture(scope="module")
def minari_root(tmp_path_factory):
    """Two tiny Minari datasets in a private folder: CartPole (discrete, 10 episodes of at most 40 steps) and
    Pendulum (continuous actions in [-2, 2], 8 episodes of 30 steps)."""
    root = tmp_path_factory.mktemp("minari")
    cartpole = gym.make("CartPole-v1", max_episode_steps=40)
    episodes = collect("CartPole-v1", episodes=10, seed=0, env_kwargs={"max_episode_steps": 40}).episodes
    write_minari(DISCRETE_ID, episodes, env=cartpole.spec, minari_path=root,
                 observation_space=cartpole.observation_space, action_space=cartpole.action_space)
    pendulum = gym.make("Pendulum-v1", max_episode_steps=30)
    write_minari(CONTINUOUS_ID, _pendulum_episodes(8, 30, seed=0), env=pendulum.spec, minari_path=root,
                 observation_space=pendulum.observation_space, action_space=pendulum.action_space)
    return root


@pytest.fixture(scope="module")
def splits(minari_root):
    """{dataset id: (training part, held-out part)}: 20% of the episodes held out, as `train --holdout 0.2`."""
    return {i: OfflineDataset.from_minari(i, minari_path=minari_root).split_episodes(0.2, seed=0)
            for i in (DISCRETE_ID, CONTINUOUS_ID)}


# (name, algorithm, dataset, config overrides): every trainable agent, and the variants that change its loss.
AGENTS = [
    ("bc-discrete", "bc", DISCRETE_ID, {}),
    ("bc-continuous-nll", "bc", CONTINUOUS_ID, {"actor_dropout": 0.5}),
    ("bc-continuous-mse", "bc", CONTINUOUS_ID, {"continuous_loss": "mse"}),
    ("naive-dqn", "naive-dqn", DISCRETE_ID, {}),
    ("naive-dqn-target", "naive-dqn", DISCRETE_ID, {"target_network": True, "target_tau": 0.5}),
    ("cql", "cql", DISCRETE_ID, {"target_tau": 0.5}),
    ("iql-discrete", "iql", DISCRETE_ID, {"target_tau": 0.5}),
    ("iql-continuous", "iql", CONTINUOUS_ID, {"target_tau": 0.5, "actor_dropout": 0.5}),
]
EXPECTED_KEY = {"bc": "heldout_loss_bc", "naive-dqn": "heldout_loss_td", "cql": "heldout_loss_td",
                "iql": "heldout_loss_q", "dt": "heldout_loss_action"}


def _trained(algo: str, train: OfflineDataset, overrides: dict, steps: int = 5):
    """An agent of `algo` after a few updates (so its target networks have moved away from its online ones)."""
    torch.manual_seed(0)
    agent = algos.get_algo(algo).make_agent(DatasetSpec.from_dataset(train), dataset=train, hidden=(32, 32),
                                            batch_size=32, **overrides)
    sampler = algos.sampler_for(algos.get_algo(algo), train, agent, seed=0)
    for _ in range(steps):
        agent.train_step(sampler.sample())
    return agent


@pytest.fixture(scope="module")
def trained(splits):
    return {name: _trained(algo, splits[data][0], overrides) for name, algo, data, overrides in AGENTS}


def test_every_trainable_algorithm_has_a_heldout_loss():
    """Every algorithm `offline-rl train` knows can train with --holdout, and names its key as the help says."""
    assert set(EXPECTED_KEY) == set(algos.available())
    help_text = next(a.help for a in build_parser()._subparsers._group_actions[0].choices["train"]._actions
                     if "--holdout" in a.option_strings)
    for algo, key in EXPECTED_KEY.items():
        assert f"{key} for " in help_text and algo in help_text.split(f"{key} for ")[1].split(",")[0]


@pytest.mark.parametrize("name,algo,data,overrides", AGENTS, ids=[a[0] for a in AGENTS])
def test_heldout_metrics_are_the_agents_own_loss_terms_and_finite(trained, splits, name, algo, data, overrides):
    agent, held = trained[name], splits[data][1]
    metrics = agent.heldout_metrics(held)
    own_terms = {f"heldout_{k}" for k in agent.losses(held.batch(torch.arange(4))) if k.startswith("loss_")}
    assert own_terms <= set(metrics) and heldout_key(agent) in metrics
    assert heldout_key(agent) == EXPECTED_KEY[algo]
    assert all(isinstance(v, float) and math.isfinite(v) for v in metrics.values()), metrics


@pytest.mark.parametrize("name,algo,data,overrides", AGENTS, ids=[a[0] for a in AGENTS])
def test_measuring_changes_no_parameter_rng_or_mode(trained, splits, name, algo, data, overrides):
    """No parameter moves, the global torch RNG is where it was, each module is given back in its mode, and the
    value does not depend on the mode it was called in (dropout off) or on the batch size."""
    agent, held = trained[name], splits[data][1]
    before = copy.deepcopy(agent.state_dict())
    modes = [m.training for m in agent_modules(agent)]
    torch.manual_seed(123)
    rng = torch.get_rng_state()
    in_train_mode = agent.heldout_metrics(held)
    assert torch.equal(torch.get_rng_state(), rng)
    assert [m.training for m in agent_modules(agent)] == modes
    for m in agent_modules(agent):
        m.eval()
    in_eval_mode = agent.heldout_metrics(held)
    for m, mode in zip(agent_modules(agent), modes):
        m.train(mode)
    assert in_train_mode == in_eval_mode
    after = agent.state_dict()
    for net, state in before["nets"].items():
        for k, v in (state or {}).items():
            assert torch.equal(v, after["nets"][net][k]), f"{net}.{k} changed"
    assert before["step"] == after["step"]
    # batches of 7 (the last one smaller) weighted by their sizes: the same mean as one batch of every transition
    small = heldout_losses(agent, held, batch_size=7)
    whole = heldout_losses(agent, held, batch_size=HELDOUT_BATCH_SIZE)
    assert len(held) % 7 and len(held) < HELDOUT_BATCH_SIZE
    assert small == pytest.approx(whole, **TOL)


def _double(net: torch.nn.Module, x: torch.Tensor, *args: torch.Tensor) -> torch.Tensor:
    """`net` evaluated in float64 (a copy), in eval mode: the by-hand losses sum in another precision."""
    with torch.no_grad():
        return copy.deepcopy(net).double().eval()(x.double(), *(a.double() for a in args))


def test_naive_dqn_heldout_td_error_by_hand(trained, splits):
    """mean (Q(s, a) - r - gamma (1 - d) max_a' Q(s', a'))^2 with the online Q (no target network), which is
    also the OPE proxy `heldout_td_error` for its greedy policy; with a target network Q_target replaces it."""
    held = splits[DISCRETE_ID][1]
    for name in ("naive-dqn", "naive-dqn-target"):
        agent = trained[name]
        x, x_next = agent.normalizer(held.observations), agent.normalizer(held.next_observations)
        target_net = agent.q if agent.q_target is None else agent.q_target
        q = _double(agent.q, x).gather(1, held.actions.view(-1, 1)).squeeze(1)
        y = held.rewards.double() + agent.config.gamma * (1 - held.terminations.double()) * \
            _double(target_net, x_next).max(1).values
        by_hand = float((q - y).pow(2).mean())
        assert agent.heldout_metrics(held)["heldout_loss_td"] == pytest.approx(by_hand, **TOL)
    agent = trained["naive-dqn"]
    assert agent.heldout_metrics(held)["heldout_loss_td"] == pytest.approx(
        heldout_td_error(agent, held, agent.config.gamma), **TOL)
    # with a target network that has moved away, the agent's own target is not the proxy's Q(s', pi(s'))
    other = trained["naive-dqn-target"]
    assert other.heldout_metrics(held)["heldout_loss_td"] != pytest.approx(
        heldout_td_error(other, held, other.config.gamma), **TOL)


def test_cql_heldout_losses_by_hand(trained, splits):
    held, agent = splits[DISCRETE_ID][1], trained["cql"]
    x, x_next = agent.normalizer(held.observations), agent.normalizer(held.next_observations)
    q_all = _double(agent.q, x)
    q = q_all.gather(1, held.actions.view(-1, 1)).squeeze(1)
    y = held.rewards.double() + agent.config.gamma * (1 - held.terminations.double()) * \
        _double(agent.q_target, x_next).max(1).values
    td, penalty = (q - y).pow(2).mean(), (torch.logsumexp(q_all, 1) - q).mean()
    got = agent.heldout_metrics(held)
    assert got["heldout_loss_td"] == pytest.approx(float(td), **TOL)
    assert got["heldout_loss_cql"] == pytest.approx(float(penalty), **TOL)
    assert got["heldout_loss"] == pytest.approx(float(td + agent.config.cql_alpha * penalty), **TOL)


def test_discrete_iql_heldout_losses_by_hand(trained, splits):
    held, agent = splits[DISCRETE_ID][1], trained["iql-discrete"]
    c = agent.config
    x, x_next = agent.normalizer(held.observations), agent.normalizer(held.next_observations)
    a = held.actions.view(-1, 1)
    v, v_next = _double(agent.v, x).squeeze(1), _double(agent.v, x_next).squeeze(1)
    q = _double(agent.q, x).gather(1, a).squeeze(1)
    q_target = _double(agent.q_target, x).gather(1, a).squeeze(1)
    y = held.rewards.double() + c.gamma * (1 - held.terminations.double()) * v_next
    u = q_target - v
    expectile = (torch.where(u < 0, 1 - c.expectile, c.expectile) * u.pow(2)).mean()
    log_pi = torch.log_softmax(_double(agent.actor.net, x), 1).gather(1, a).squeeze(1)
    awr = -(torch.exp(c.beta * u).clamp(max=c.max_weight) * log_pi).mean()
    got = agent.heldout_metrics(held)
    assert got["heldout_loss_q"] == pytest.approx(float((q - y).pow(2).mean()), **TOL)
    assert got["heldout_loss_v"] == pytest.approx(float(expectile), **TOL)
    assert got["heldout_loss_pi"] == pytest.approx(float(awr), **TOL)


def test_continuous_iql_heldout_td_error_by_hand(trained, splits):
    """sum over the twin critics of mean (r + gamma (1 - d) V(s') - Q_i(s, a))^2, a mapped from [-2, 2] into
    the actor's (-1, 1); the actor's dropout is off."""
    held, agent = splits[CONTINUOUS_ID][1], trained["iql-continuous"]
    x, x_next = agent.normalizer(held.observations), agent.normalizer(held.next_observations)
    scaled = held.actions / 2.0
    assert torch.allclose(agent.action_scale, torch.tensor([2.0]))
    q = _double(agent.q, x, scaled)  # (n_critics, N)
    y = held.rewards.double() + agent.config.gamma * (1 - held.terminations.double()) * \
        _double(agent.v, x_next).squeeze(1)
    by_hand = float((q - y).pow(2).mean(1).sum())
    assert agent.heldout_metrics(held)["heldout_loss_q"] == pytest.approx(by_hand, **TOL)


def test_bc_heldout_action_loss_by_hand(trained, splits):
    """Discrete: -mean log softmax(f(s))_a; continuous NLL: -mean log pi(a | s) with dropout off; MSE:
    mean ||2 tanh(mu(s)) - a||^2 (the actor's bound is the box's 2)."""
    held = splits[DISCRETE_ID][1]
    agent = trained["bc-discrete"]
    logits = _double(agent.actor.net, agent.normalizer(held.observations))
    nll = -torch.log_softmax(logits, 1).gather(1, held.actions.view(-1, 1)).mean()
    assert agent.heldout_metrics(held)["heldout_loss_bc"] == pytest.approx(float(nll), **TOL)
    assert float(F.cross_entropy(logits, held.actions)) == pytest.approx(float(nll))

    held = splits[CONTINUOUS_ID][1]
    agent = trained["bc-continuous-nll"]
    actor = copy.deepcopy(agent.actor).double().eval()
    with torch.no_grad():
        by_hand = -actor.log_prob(agent.normalizer(held.observations).double(), held.actions.double()).mean()
    assert agent.heldout_metrics(held)["heldout_loss_bc"] == pytest.approx(float(by_hand), **TOL)

    agent = trained["bc-continuous-mse"]
    actor = copy.deepcopy(agent.actor).double().eval()
    with torch.no_grad():
        loc, _ = actor.distribution(agent.normalizer(held.observations).double())
    mse = (2.0 * torch.tanh(loc) - held.actions.double()).pow(2).sum(1).mean()
    assert agent.heldout_metrics(held)["heldout_loss_bc"] == pytest.approx(float(mse), **TOL)


def test_filtered_bc_measures_the_best_heldout_episodes(splits):
    """%BC clones the best episodes, so its held-out loss is on the best `top_fraction` of the held-out ones."""
    train, held = splits[DISCRETE_ID]
    agent = _trained("bc", train, {"top_fraction": 0.5}, steps=2)
    best = held.top_episodes(0.5)
    assert best.n_episodes < held.n_episodes
    assert agent.heldout_metrics(held) == heldout_losses(agent, best)
    assert agent.heldout_metrics(held) != heldout_losses(agent, held)


def test_heldout_losses_refuses_an_empty_dataset_or_batch(trained, splits):
    agent, held = trained["naive-dqn"], splits[DISCRETE_ID][1]
    with pytest.raises(ValueError, match="batch_size must be at least 1"):
        heldout_losses(agent, held, batch_size=0)
    with pytest.raises(ValueError, match="no transitions"):
        heldout_losses(agent, held.episodes_where(torch.zeros(held.n_episodes, dtype=torch.bool)))


@pytest.mark.parametrize("algo,data", [("bc", DISCRETE_ID), ("naive-dqn", DISCRETE_ID), ("cql", DISCRETE_ID),
                                       ("iql", DISCRETE_ID), ("iql", CONTINUOUS_ID), ("bc", CONTINUOUS_ID)])
def test_train_holdout_names_the_lowest_of_the_agents_key(minari_root, splits, tmp_path, algo, data):
    out = tmp_path / algo
    config = RunConfig(algo, data, out=str(out), steps=20, batch=32, overrides={"hidden": [32, 32]},
                       minari_path=str(minari_root), eval_every=0, final_episodes=0, log_every=10,
                       checkpoint_every=0, holdout=0.2)
    result = runs.train_run(config)
    assert result.ok
    summary = json.loads((out / "summary.json").read_text())
    log, h = summary["curves"], summary["holdout"]
    key = EXPECTED_KEY[algo]
    assert h["metric"] == key and h["episodes_heldout"] == splits[data][1].n_episodes
    curve = log["metrics"][key]
    assert len(curve) == len(log["steps"]) == 2
    assert h["best_loss"] == min(curve) and h["final_loss"] == curve[-1]
    assert h["best_step"] == log["steps"][curve.index(min(curve))]
    # every held-out term is logged, and the last is the final weights' loss on the same held-out episodes
    agent, _, _ = runs.load_run(out)
    recomputed = agent.heldout_metrics(splits[data][1])
    assert set(recomputed) == set(h["metrics"])
    assert recomputed[key] == pytest.approx(curve[-1], rel=1e-5)


def test_the_command_line_trains_with_holdout(minari_root, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["train", "naive-dqn", "--dataset", DISCRETE_ID, "--minari-path", str(minari_root), "--steps", "10",
                 "--log-every", "5", "--eval-every", "0", "--final-episodes", "0", "--checkpoint-every", "0",
                 "--holdout", "0.2", "--out", str(out)]) in (0, None)
    assert "held-out heldout_loss_td:" in capsys.readouterr().out
    assert json.loads((out / "summary.json").read_text())["holdout"]["metric"] == "heldout_loss_td"
