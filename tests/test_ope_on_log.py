"""Policies of the episode so far in off-policy evaluation (`on_log`, offline_rl.ope.policy): a Markov policy asked
through `on_log` gives the estimates it gives itself; a hand-built history-dependent policy's WIS equals the sum
written out by hand; the DT's answers along a log equal a step-by-step rollout of its own policy replaying the
logged actions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from offline_rl.algos.bc import BehavioralCloning
from offline_rl.algos.decision_transformer import (
    DecisionTransformerAgent,
    conditioned_returns_to_go,
    greedy_actions_on_log,
)
from offline_rl.collect import collect_dataset
from offline_rl.data import OfflineDataset
from offline_rl.ope import FQEConfig, collector_behaviour_probs, fit_fqe, fit_fqe_stacked, per_decision_wis
from offline_rl.ope.doubly_robust import weighted_doubly_robust
from offline_rl.ope.policy import DiscretePolicy, DTLogPolicy, LogAnswers, policy_from_agent
from offline_rl.ope.proxies import action_log_likelihood

FAST_FQE = dict(steps=60, batch_size=64, bootstrap=20, log_every=20)


class OnLogOnly:
    """A Markov policy that answers only through `on_log`: pi(. | s_t) at every row's state and next state."""

    discrete = True

    def __init__(self, markov: DiscretePolicy):
        self.markov = markov

    def on_log(self, dataset: OfflineDataset) -> LogAnswers:
        return LogAnswers(self.markov.probs(dataset.observations), self.markov.probs(dataset.next_observations))

    def probs(self, obs: torch.Tensor) -> torch.Tensor:
        raise AssertionError("an estimator asked probs() of a policy that has on_log")


@pytest.fixture(scope="module")
def log() -> OfflineDataset:
    return collect_dataset("CartPole-v1", episodes=8, random_fraction=0.7, seed=0)


@pytest.fixture(scope="module")
def markov(log: OfflineDataset) -> DiscretePolicy:
    torch.manual_seed(0)
    agent = BehavioralCloning(obs_dim=log.obs_dim, n_actions=2)
    return policy_from_agent(agent, temperature=1.0)


def test_markov_policy_through_on_log_gives_the_same_estimates(log: OfflineDataset, markov: DiscretePolicy) -> None:
    wrapped = OnLogOnly(markov)
    config = FQEConfig(**FAST_FQE)
    own, through = fit_fqe(markov, log, config, progress=False), fit_fqe(wrapped, log, config, progress=False)
    assert through.value == own.value and (through.ci_low, through.ci_high) == (own.ci_low, own.ci_high)
    np.testing.assert_array_equal(through.initial_values, own.initial_values)
    stacked_own = fit_fqe_stacked([markov, markov], log, config, progress=False)
    stacked_through = fit_fqe_stacked([markov, wrapped], log, config, progress=False)
    assert [e.value for e in stacked_through] == [e.value for e in stacked_own]
    mu = collector_behaviour_probs(log)
    wis_own, wis_through = per_decision_wis(markov, mu, log, 0.99), per_decision_wis(wrapped, mu, log, 0.99)
    assert (wis_through.value, wis_through.ordinary, wis_through.ess) == (wis_own.value, wis_own.ordinary, wis_own.ess)
    dr_own = weighted_doubly_robust(markov, mu, log, 0.99, own.q_function)
    assert weighted_doubly_robust(wrapped, mu, log, 0.99, own.q_function).value == dr_own.value
    assert action_log_likelihood(wrapped, log) == action_log_likelihood(markov, log)


class RepeatsLastAction:
    """pi(a_t = a_{t-1} | h_t) = 0.8 (0.5 at t = 0): a policy of the episode so far, not of the observation."""

    discrete = True

    def on_log(self, dataset: OfflineDataset) -> LogAnswers:
        def probs_after(previous: torch.Tensor, first: torch.Tensor) -> torch.Tensor:
            repeat = torch.nn.functional.one_hot(previous, 2).float() * 0.6 + 0.2  # 0.8 on a_{t-1}, 0.2 off
            return torch.where(first[:, None], torch.full_like(repeat, 0.5), repeat)

        previous = torch.cat([dataset.actions[:1], dataset.actions[:-1]])
        at_rows = probs_after(previous, dataset.timesteps == 0)
        at_next = probs_after(dataset.actions, torch.zeros(len(dataset), dtype=torch.bool))
        return LogAnswers(at_rows, at_next)

    def probs(self, obs: torch.Tensor) -> torch.Tensor:
        raise AssertionError("asked for a Markov answer")


def test_wis_of_a_history_dependent_policy_equals_the_hand_computed_sum() -> None:
    obs = np.zeros((5, 1), np.float32)
    # Two episodes: actions (0, 0, 1) with rewards (1, 2, 3), then (1, 1) with rewards (4, 5).
    log = OfflineDataset.from_arrays(obs, np.array([0, 0, 1, 1, 1]), np.array([1.0, 2.0, 3.0, 4.0, 5.0]), obs,
                                     np.array([False, False, True, False, True]), np.zeros(5, bool))
    assert log.discrete and log.n_episodes == 2
    mu = torch.tensor([0.5, 0.5, 0.5, 0.25, 0.25], dtype=torch.float64)
    gamma = 0.9
    # rho by hand: episode 0: pi = 0.5 (t = 0), 0.8 (repeats 0), 0.2 (switches to 1); episode 1: 0.5, 0.8.
    rho = [[0.5 / 0.5, 0.5 / 0.5 * 0.8 / 0.5, 0.5 / 0.5 * 0.8 / 0.5 * 0.2 / 0.5],
           [0.5 / 0.25, 0.5 / 0.25 * 0.8 / 0.25, 0.5 / 0.25 * 0.8 / 0.25]]  # an ended episode keeps its weight
    rewards = [[1.0, 2.0, 3.0], [4.0, 5.0, 0.0]]
    wis = sum(gamma ** t * sum(rho[i][t] * rewards[i][t] for i in range(2)) / sum(rho[i][t] for i in range(2))
              for t in range(3))
    ordinary = sum(gamma ** t * rho[i][t] * rewards[i][t] for i in range(2) for t in range(3)) / 2
    est = per_decision_wis(RepeatsLastAction(), mu, log, gamma)
    # the policy answers in float32 (0.8 and 0.2 to ~1e-8): equal to that round-off
    assert est.value == pytest.approx(wis, rel=1e-6) and est.ordinary == pytest.approx(ordinary, rel=1e-6)


def test_on_log_answers_are_checked(log: OfflineDataset) -> None:
    class WrongRows(RepeatsLastAction):
        def on_log(self, dataset: OfflineDataset) -> LogAnswers:
            answers = super().on_log(dataset)
            return LogAnswers(answers.at_rows[:-1], answers.at_next)

    with pytest.raises(ValueError, match="at_rows has"):
        per_decision_wis(WrongRows(), collector_behaviour_probs(log), log, 0.99)
    with pytest.raises(ValueError, match="episode so far"):
        policy_from_agent(DecisionTransformerAgent(obs_dim=4, n_actions=2, target_return=100.0))


def dt_agent(discrete: bool, seed: int = 0) -> DecisionTransformerAgent:
    torch.manual_seed(seed)
    sizes = {"n_actions": 2} if discrete else {"action_dim": 1}
    return DecisionTransformerAgent(obs_dim=4, **sizes, target_return=60.0, context=4, embed_dim=16, n_layers=2,
                                    n_heads=2, max_timestep=64, dropout=0.1, sample_actions=False,
                                    obs_mean=[0.0, 0.1, 0.0, -0.1], obs_std=[1.0, 2.0, 0.5, 1.5])


def rollout_replaying_the_log(agent: DecisionTransformerAgent, log: OfflineDataset, target: float
                              ) -> tuple[np.ndarray, np.ndarray]:
    """The DT's own policy stepped through each logged episode, shown the logged actions and rewards: the action it
    takes at every row's state, and at the episode's last next state."""
    policy = agent.policy(target)
    at_rows, at_last_next = [], []
    for e in range(log.n_episodes):
        policy.reset(1)
        start, length = int(log.episode_starts[e]), int(log.episode_lengths[e])
        for t in range(start, start + length):
            at_rows.append(policy.act(log.observations[t:t + 1].numpy())[0])
            with torch.inference_mode():  # the history holds the logged action, not the policy's own
                policy.actions[:, -1] = log.actions[t]
            policy.observe(log.rewards[t:t + 1].numpy(), np.array([False]))
        at_last_next.append(policy.act(log.next_observations[start + length - 1:start + length].numpy())[0])
    return np.stack(at_rows), np.stack(at_last_next)


@pytest.mark.parametrize("discrete", [True, False])
def test_dt_answers_on_the_log_equal_its_own_policy_replaying_the_log(discrete: bool) -> None:
    # episodes of 8-40 steps: longer than the context of 4 (the window slides) and at their start shorter (padding)
    log = collect_dataset("CartPole-v1", episodes=6, random_fraction=0.7, seed=3)
    if not discrete:  # the same log with one continuous action in [-1, 1]
        log = OfflineDataset.from_arrays(log.observations.numpy(), (log.actions.float() * 2 - 1).view(-1, 1).numpy(),
                                         log.rewards.numpy(), log.next_observations.numpy(),
                                         log.terminations.numpy().astype(bool), log.truncations.numpy().astype(bool))
    agent = dt_agent(discrete)
    target = 37.0
    at_rows, at_next = greedy_actions_on_log(agent, log, target, batch_size=16)  # several batches of windows
    assert agent.model.training  # left as it was
    rolled, rolled_last_next = rollout_replaying_the_log(agent, log, target)
    last = (log.episode_starts + log.episode_lengths - 1).numpy()
    within = np.setdiff1d(np.arange(len(log)), last)
    if discrete:
        np.testing.assert_array_equal(at_rows.numpy(), rolled)
        np.testing.assert_array_equal(at_next.numpy()[within], rolled[within + 1])  # s'_t is s_{t+1} in an episode
        np.testing.assert_array_equal(at_next.numpy()[last], rolled_last_next)
    else:  # the same sums in other batch shapes: equal to round-off (and sensitive to every token: an untrained
        # discrete DT's argmax barely moves with the returns-to-go, its continuous action does)
        np.testing.assert_allclose(at_rows.numpy(), rolled, atol=1e-5)
        np.testing.assert_allclose(at_next.numpy()[within], rolled[within + 1], atol=1e-5)
        np.testing.assert_allclose(at_next.numpy()[last], rolled_last_next, atol=1e-5)


def test_conditioned_returns_to_go_count_down_from_the_target() -> None:
    log = collect_dataset("CartPole-v1", episodes=3, random_fraction=0.7, seed=1)
    rtg = conditioned_returns_to_go(log, 50.0)
    assert bool((rtg[log.episode_starts] == 50.0).all())
    assert torch.equal(rtg, 50.0 - log.timesteps.float())  # CartPole: reward 1 at every step


def test_dt_log_policy_in_the_estimators(log: OfflineDataset) -> None:
    agent = dt_agent(True, seed=1)
    pi = DTLogPolicy(agent, target_return=100.0)
    at_rows, _ = greedy_actions_on_log(agent, log, 100.0)
    agreement = action_log_likelihood(pi, log)["agreement"]
    assert agreement == pytest.approx(float((at_rows == log.actions).double().mean()))
    est = fit_fqe(pi, log, FQEConfig(**FAST_FQE), progress=False)
    assert math.isfinite(est.value)
    with pytest.raises(ValueError, match="along a log only"):
        pi.probs(log.observations)
