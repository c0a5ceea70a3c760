"""Off-policy evaluation (offline_rl.ope): FQE against exact policy evaluation on the chain, importance sampling's
(un)biasedness and weights, doubly robust with an exact Q, the proxies, and the errors for bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from offline_rl.algos.bc import BehavioralCloning
from offline_rl.algos.decision_transformer import DecisionTransformerAgent
from offline_rl.algos.iql_continuous import IQLContinuousAgent
from offline_rl.algos.naive_dqn import NaiveDQN
from offline_rl.collect import collect, collect_dataset
from offline_rl.data import OfflineDataset
from offline_rl.gridworld import ChainEnv
from offline_rl.ope import (
    ContinuousPolicy,
    DiscretePolicy,
    FQEConfig,
    collector_behaviour_probs,
    fit_fqe,
    fitted_behaviour_probs,
    fqe_target,
    per_decision_wis,
    policy_from_agent,
    tabular_policy,
    weighted_doubly_robust,
)
from offline_rl.ope.fqe import bootstrap_interval, logged_next_actions, td_loss_trend
from offline_rl.ope.importance_sampling import followed_argmax, pdis_values
from offline_rl.ope.proxies import action_log_likelihood, heldout_td_error, own_initial_q

CHAIN_LENGTH, GAMMA = 5, 0.9
# Full-batch Adam on a linear Q of one-hot states (a table): the regression has no sampling noise, and the
# Polyak target (tau 0.5) passes value on with a time constant of ~1 / (0.5 * 0.1) = 20 steps; 800 steps put
# the fixed point within ~1e-5 (measured: max error 1.6e-5 deterministic, 8e-7 stochastic; 600 steps: 2.4e-5).
TABULAR_FQE = dict(gamma=GAMMA, steps=800, lr=0.05, target_tau=0.5, hidden=(), bootstrap=200, log_every=200)


def chain_step(env: ChainEnv, state: int, action: int) -> tuple[np.ndarray, np.ndarray, float, bool, int]:
    """(obs, next obs, reward, terminated, next state) of one step of the chain from `state`."""
    env._s = state
    obs = env._obs()
    next_obs, reward, terminated, _, _ = env.step(action)
    return obs, next_obs, float(reward), bool(terminated), env._s


def covering_chain_log(env: ChainEnv) -> OfflineDataset:
    """Every (state, action) pair of the chain once, each a one-step episode (truncated where the chain goes on:
    the next state still has a future, so FQE bootstraps from it)."""
    episodes = []
    for s in range(env.length):
        for a in (0, 1):
            obs, next_obs, r, term, _ = chain_step(env, s, a)
            episodes.append({"observations": np.stack([obs, next_obs]), "actions": np.array([a]),
                             "rewards": np.array([r]), "terminations": np.array([term]),
                             "truncations": np.array([not term])})
    return OfflineDataset.from_episodes(episodes, env.observation_space, env.action_space)


def exact_values(env: ChainEnv, pi: np.ndarray, gamma: float) -> np.ndarray:
    """V^pi of every state, solving the linear system V = r_pi + gamma P_pi V."""
    n = env.length
    P, r = np.zeros((n, n)), np.zeros(n)
    for s in range(n):
        for a in (0, 1):
            _, _, reward, term, s_next = chain_step(env, s, a)
            r[s] += pi[s, a] * reward
            if not term:
                P[s, s_next] += pi[s, a]
    return np.linalg.solve(np.eye(n) - gamma * P, r)


POLICIES = {"deterministic": np.tile([0.0, 1.0], (CHAIN_LENGTH, 1)),  # always on to the goal
            "stochastic": np.array([[0.3, 0.7], [0.5, 0.5], [0.2, 0.8], [0.6, 0.4], [0.1, 0.9]])}


@pytest.fixture(scope="module")
def chain():
    env = ChainEnv(CHAIN_LENGTH)
    return env, covering_chain_log(env)


@pytest.fixture(scope="module")
def chain_fits(chain):
    env, log = chain
    return {name: fit_fqe(tabular_policy(torch.tensor(pi)), log, FQEConfig(batch_size=len(log), **TABULAR_FQE),
                          progress=False) for name, pi in POLICIES.items()}


@pytest.mark.parametrize("name", list(POLICIES))
def test_fqe_equals_exact_policy_evaluation_on_the_chain(chain, chain_fits, name):
    env, log = chain
    exact = exact_values(env, POLICIES[name], GAMMA)
    start_states = log.observations[log.episode_starts].argmax(-1).numpy()
    est = chain_fits[name]
    np.testing.assert_allclose(est.initial_values, exact[start_states], atol=1e-3)
    assert est.value == pytest.approx(exact[start_states].mean(), abs=1e-3)
    assert exact.max() > 1.0 and len(est.initial_values) == log.n_episodes  # a real test: values far from 0


def test_bootstrap_interval_contains_the_estimate(chain_fits):
    for est in chain_fits.values():
        assert est.ci_low <= est.value <= est.ci_high
        assert est.ci_high - est.ci_low > 0  # the start states' values differ, so the interval has a width
    low, high = bootstrap_interval(np.full(10, 3.0), 100)
    assert low == high == 3.0
    assert all(math.isnan(x) for x in bootstrap_interval(np.arange(5.0), 0))


def test_fqe_target_hook_matches_the_package_target(chain):
    _, log = chain
    pi = tabular_policy(torch.tensor(POLICIES["stochastic"]))
    config = FQEConfig(**{**TABULAR_FQE, "steps": 200}, batch_size=4)

    def target(q_next_online, q_next_target, next_policy_probs, next_logged_actions, rewards, terminations, gamma):
        return fqe_target(q_next_target, next_policy_probs, rewards, terminations, gamma)

    default = fit_fqe(pi, log, config, progress=False)
    hooked = fit_fqe(pi, log, config, progress=False, target_fn=target)
    np.testing.assert_allclose(hooked.initial_values, default.initial_values, rtol=1e-5, atol=1e-5)


def test_logged_next_actions_are_the_next_rows_within_an_episode():
    ds = collect_dataset("offline_rl/Chain-v0", episodes=30, policy="random", seed=1)
    nxt = logged_next_actions(ds)
    last = ds.episode_starts + ds.episode_lengths - 1
    inside = torch.ones(len(ds), dtype=torch.bool)
    inside[last] = False
    assert torch.equal(nxt[inside], ds.actions[1:][inside[:-1]])
    assert torch.equal(nxt[last], ds.actions[last])


def test_fqe_continuous_constant_rewards():
    """Two-step episodes with reward 1 per step: V(s0) = 1 + gamma, whatever the actions."""
    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(40):
        obs = np.stack([np.zeros(2), np.ones(2), 2 * np.ones(2)]).astype(np.float32)
        episodes.append({"observations": obs, "actions": rng.uniform(-1, 1, (2, 1)).astype(np.float32),
                         "rewards": np.ones(2), "terminations": np.array([False, True]),
                         "truncations": np.array([False, False])})
    log = OfflineDataset.from_episodes(episodes)
    policy = ContinuousPolicy(lambda obs: torch.zeros(obs.shape[0], 1), action_dim=1)
    est = fit_fqe(policy, log, FQEConfig(gamma=0.5, steps=1500, lr=3e-3, hidden=(32,), bootstrap=50), progress=False)
    assert est.value == pytest.approx(1.5, abs=0.02)


def test_clip_target_holds_q_within_the_value_bounds(chain):
    """A target of 1000 everywhere, far above what the chain's rewards allow (goal reward 10, upper bound
    10 / (1 - 0.9) = 100): clipped, the tabular fit converges to the bound itself; unclipped, it runs past it."""
    _, log = chain
    upper = log.value_bounds(GAMMA)["upper"]
    pi = tabular_policy(torch.tensor(POLICIES["stochastic"]))

    def too_high(rewards, **_):
        return torch.full_like(rewards, 1000.0)

    config = dict(TABULAR_FQE, batch_size=len(log), bootstrap=0, lr=0.2, steps=2000)  # Adam moves ~lr per step
    clipped = fit_fqe(pi, log, FQEConfig(**config, clip_target=True), progress=False, target_fn=too_high)
    free = fit_fqe(pi, log, FQEConfig(**config), progress=False, target_fn=too_high)
    np.testing.assert_allclose(clipped.initial_values, upper, atol=0.01)
    assert upper == pytest.approx(100.0) and free.initial_values.min() > upper + 10.0


def test_reward_scale_layer_norm_and_grad_clip_keep_the_fixed_point(chain):
    """Q = net / reward_scale is the same Q^pi in the log's units (and its TD loss is reported in them); layer norm
    and gradient clipping change the fit's path, not its fixed point: each still matches exact evaluation."""
    env, log = chain
    exact = exact_values(env, POLICIES["stochastic"], GAMMA)[log.observations[log.episode_starts].argmax(-1).numpy()]
    pi = tabular_policy(torch.tensor(POLICIES["stochastic"]))
    base = dict(TABULAR_FQE, batch_size=len(log), bootstrap=0)
    scaled = fit_fqe(pi, log, FQEConfig(**{**base, "lr": 0.005}, reward_scale=0.1), progress=False)
    np.testing.assert_allclose(scaled.initial_values, exact, atol=1e-3)
    assert scaled.q_function.reward_scale == 0.1 and scaled.final_td_loss < 1e-5
    clipped = fit_fqe(pi, log, FQEConfig(**{**base, "steps": 1600}, max_grad_norm=0.5), progress=False)
    np.testing.assert_allclose(clipped.initial_values, exact, atol=0.01)
    normed = fit_fqe(pi, log, FQEConfig(gamma=GAMMA, steps=3000, lr=3e-3, target_tau=0.2, hidden=(32,),
                                        batch_size=len(log), bootstrap=0, layer_norm=True), progress=False)
    assert any(isinstance(m, torch.nn.LayerNorm) for m in normed.q_function.net)
    np.testing.assert_allclose(normed.initial_values, exact, atol=0.05)


def test_td_loss_trend():
    flat = [(i, 2.0) for i in range(40)]
    rising = [(i, 1.0 + i) for i in range(40)]
    assert td_loss_trend(flat) == pytest.approx(1.0)
    assert td_loss_trend(rising) == pytest.approx(np.mean([36.0, 37, 38, 39, 40]) / np.mean([31.0, 32, 33, 34, 35]))
    assert math.isnan(td_loss_trend(flat[:3]))
    with pytest.raises(ValueError, match="last must be in"):
        td_loss_trend(flat, last=0.0)


# ---------------------------------------------------------------------- importance sampling
BANDIT_REWARDS = np.array([1.0, 0.0, 3.0])
BANDIT_MU = np.array([0.5, 0.3, 0.2])
BANDIT_PI = np.array([0.1, 0.2, 0.7])


def bandit_draws(shape: tuple[int, ...], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Actions drawn from the behaviour BANDIT_MU and their rewards r(a) + N(0, 1), arrays of `shape`."""
    rng = np.random.default_rng(seed)
    actions = rng.choice(3, size=shape, p=BANDIT_MU)
    return actions, BANDIT_REWARDS[actions] + rng.standard_normal(shape)


def bandit_target() -> DiscretePolicy:
    return DiscretePolicy(lambda obs: torch.tensor(BANDIT_PI, dtype=torch.float32).expand(obs.shape[0], 3), 3)


def test_per_decision_wis_on_a_bandit_log_is_the_weighted_mean():
    actions, rewards = bandit_draws((50,), seed=0)
    n = len(actions)
    log = OfflineDataset.from_arrays(np.zeros((n, 1)), actions, rewards, np.zeros((n, 1)), np.ones(n), np.zeros(n))
    est = per_decision_wis(bandit_target(), torch.as_tensor(BANDIT_MU[actions]), log, gamma=0.99)
    ratio = BANDIT_PI[actions] / BANDIT_MU[actions]
    assert est.value == pytest.approx((ratio * rewards).sum() / ratio.sum(), rel=1e-6)
    assert est.ordinary == pytest.approx((ratio * rewards).mean(), rel=1e-6)
    assert est.ess == pytest.approx(ratio.sum() ** 2 / (ratio ** 2).sum(), rel=1e-6)


@pytest.mark.parametrize("episodes", [50, 500])
def test_importance_sampling_is_unbiased_on_a_one_step_bandit(episodes):
    """The mean of 2000 independent estimates (each from its own log) against the true value, within 3 standard
    errors. Ordinary PDIS is unbiased at any size; WIS's bias is of order 1/n: measured here, -0.038 at 50 episodes
    (5 standard errors of this mean, so WIS is not tested there) and -0.004 at 500 (1.7 standard errors)."""
    true_value = float(BANDIT_PI @ BANDIT_REWARDS)
    actions, rewards = bandit_draws((2000, episodes, 1), seed=episodes)
    weights = torch.as_tensor(BANDIT_PI[actions] / BANDIT_MU[actions])  # (logs, episodes, 1 step)
    wis, ordinary = (v.numpy() for v in pdis_values(weights, torch.as_tensor(rewards)))
    checked = [ordinary] + ([wis] if episodes >= 500 else [])
    for values in checked:
        se = values.std(ddof=1) / math.sqrt(len(values))
        assert abs(values.mean() - true_value) < 3 * se, (values.mean(), true_value, se)
    assert np.std(wis) < np.std(ordinary)  # the point of weighting


def chain_random_log(episodes: int = 200, seed: int = 0) -> OfflineDataset:
    """Uniformly random episodes of the chain from its start: each ends at the first action 0 (or the goal)."""
    return collect_dataset("offline_rl/Chain-v0", episodes=episodes, policy="random", seed=seed,
                           env_kwargs={"length": CHAIN_LENGTH})


def test_deterministic_target_weights_vanish_off_the_argmax():
    log = chain_random_log()
    mu = collector_behaviour_probs(log)
    assert torch.allclose(mu, torch.full_like(mu, 0.5))
    argmax = tabular_policy(torch.tensor(POLICIES["deterministic"]))  # always action 1
    est = per_decision_wis(argmax, mu, log, gamma=GAMMA)
    followed = followed_argmax(argmax, log).numpy()
    assert 0 < followed.sum() < log.n_episodes  # both kinds of episode are there
    weights = est.episode_weights
    assert np.all(weights[~followed] == 0)
    lengths = log.episode_lengths.numpy()
    np.testing.assert_allclose(weights[followed], 2.0 ** lengths[followed])  # prod of pi/mu = 1 / 0.5 per step
    assert est.alive_episodes == followed.sum()
    soft = tabular_policy(torch.tensor(POLICIES["stochastic"]))
    assert np.all(per_decision_wis(soft, mu, log, gamma=GAMMA).episode_weights > 0)  # softened: none vanishes


def test_known_behaviour_probabilities_of_the_cartpole_collectors():
    log = collect_dataset("CartPole-v1", episodes=10, random_fraction=0.7, seed=0)
    mu = collector_behaviour_probs(log)
    h = (log.observations[:, 2] + 0.5 * log.observations[:, 3] > 0).long()
    expected = torch.where(log.actions == h, 0.35 + 0.3, 0.35).double()
    assert torch.allclose(mu, expected)
    # With the behaviour itself as the target every ratio is 1, and WIS is the log's mean discounted return.
    behaviour = DiscretePolicy(lambda obs: 0.35 + 0.3 * torch.nn.functional.one_hot(
        (obs[:, 2] + 0.5 * obs[:, 3] > 0).long(), 2).float(), 2)
    est = per_decision_wis(behaviour, mu, log, gamma=0.99)
    mc = float(log.discounted_returns(0.99)[log.episode_starts].double().mean())
    assert est.value == pytest.approx(mc, rel=1e-5) and est.ordinary == pytest.approx(mc, rel=1e-5)
    assert est.ess == pytest.approx(log.n_episodes)
    misleading = collect_dataset("CartPole-v1", episodes=3, policy="misleading", seed=0)
    mu = collector_behaviour_probs(misleading)
    h = (misleading.observations[:, 2] + 0.5 * misleading.observations[:, 3] > 0).long()
    assert torch.allclose(mu, torch.where(misleading.actions == h, 0.4, 0.6).double())


def test_doubly_robust_with_an_exact_q_is_exact(chain_fits):
    """In the deterministic chain, r + gamma V(s') - Q(s, a) = 0 for the exact Q: every correction vanishes and
    the estimate is V(start), whatever the weights."""
    env = ChainEnv(CHAIN_LENGTH)
    log = chain_random_log()
    mu = collector_behaviour_probs(log)
    for name, pi in POLICIES.items():
        est = weighted_doubly_robust(tabular_policy(torch.tensor(pi)), mu, log, GAMMA, chain_fits[name].q_function)
        assert est.value == pytest.approx(exact_values(env, pi, GAMMA)[0], abs=1e-3)


# ---------------------------------------------------------------------- agents and proxies
def test_policy_from_agent_greedy_and_softened():
    torch.manual_seed(0)
    obs = torch.randn(16, 4)
    dqn = NaiveDQN(4, 2)
    greedy = policy_from_agent(dqn).probs(obs)
    assert torch.equal(greedy.argmax(-1), dqn.act(obs)) and torch.equal(greedy.sum(-1), torch.ones(16))
    soft = policy_from_agent(dqn, temperature=0.5).probs(obs)
    assert torch.allclose(soft, torch.softmax(dqn.q_values(obs) / 0.5, -1))
    bc = BehavioralCloning(4, n_actions=2)
    assert torch.equal(policy_from_agent(bc, temperature=1.0).probs(obs).argmax(-1), bc.act(obs))
    iql = IQLContinuousAgent(4, 3)
    cont = policy_from_agent(iql)
    assert not cont.discrete and cont.actions(obs).shape == (16, 3)
    with pytest.raises(ValueError, match="continuous actions"):
        policy_from_agent(iql, temperature=1.0)
    with pytest.raises(ValueError, match="temperature"):
        policy_from_agent(dqn, temperature=0.0)
    with pytest.raises(ValueError, match="the episode so far"):
        policy_from_agent(DecisionTransformerAgent(4, n_actions=2))


def test_proxies_on_a_q_agent():
    log = collect_dataset("CartPole-v1", episodes=5, seed=0)
    torch.manual_seed(0)
    dqn = NaiveDQN(4, 2)
    s0 = log.observations[log.episode_starts]
    assert own_initial_q(dqn, log) == pytest.approx(float(dqn.q_values(s0).max(-1).values.mean()), rel=1e-5)
    q = dqn.q_values(log.observations).gather(1, log.actions.view(-1, 1)).squeeze(1)
    y = log.rewards + 0.99 * (1 - log.terminations) * dqn.q_values(log.next_observations).max(-1).values
    assert heldout_td_error(dqn, log, 0.99) == pytest.approx(float((q - y).pow(2).mean()), rel=1e-4)
    fit = action_log_likelihood(dqn, log)
    assert fit["agreement"] == pytest.approx(float((dqn.act(log.observations) == log.actions).float().mean()))
    with pytest.raises(ValueError, match="no Q-function"):
        own_initial_q(BehavioralCloning(4, n_actions=2), log)


# ---------------------------------------------------------------------- clear errors
def test_clear_errors_for_bad_input(chain):
    _, log = chain
    quick = FQEConfig(steps=1, bootstrap=0)
    three = DiscretePolicy(lambda obs: torch.full((obs.shape[0], 3), 1 / 3), 3)
    with pytest.raises(ValueError, match="over 3 actions, the log has 2"):
        fit_fqe(three, log, quick, progress=False)
    with pytest.raises(ValueError, match="over 3 actions"):
        per_decision_wis(three, torch.full((len(log),), 0.5), log, 0.9)
    bad = covering_chain_log(ChainEnv(CHAIN_LENGTH))
    bad.observations[3, 0] = float("nan")
    pi = tabular_policy(torch.tensor(POLICIES["stochastic"]))
    with pytest.raises(ValueError, match="'observations' hold NaN"):
        fit_fqe(pi, bad, quick, progress=False)
    empty = log.episodes_where(torch.zeros(log.n_episodes, dtype=torch.bool))
    with pytest.raises(ValueError, match="the log is empty"):
        fit_fqe(pi, empty, quick, progress=False)
    with pytest.raises(ValueError, match="continuous"):
        fit_fqe(ContinuousPolicy(lambda obs: torch.zeros(obs.shape[0], 1), 1), log, quick, progress=False)
    not_probs = DiscretePolicy(lambda obs: torch.ones(obs.shape[0], 2), 2)
    with pytest.raises(ValueError, match="rows summing to 1"):
        fit_fqe(not_probs, log, quick, progress=False)
    with pytest.raises(ValueError, match="behaviour_probs must lie in"):
        per_decision_wis(pi, torch.zeros(len(log)), log, 0.9)
    with pytest.raises(ValueError, match="FQEConfig.gamma"):
        FQEConfig(gamma=1.0)
    with pytest.raises(ValueError, match="FQEConfig.target_tau"):
        FQEConfig(target_tau=0.0)
    with pytest.raises(ValueError, match="FQEConfig.reward_scale"):
        FQEConfig(reward_scale=0.0)
    with pytest.raises(ValueError, match="FQEConfig.max_grad_norm"):
        FQEConfig(max_grad_norm=-1.0)
    with pytest.raises(ValueError, match="FQEConfig.clip_target"):
        FQEConfig(clip_target="yes")


def test_collector_probabilities_need_a_known_collector():
    episodes = collect("CartPole-v1", episodes=2, seed=0).episodes
    log = OfflineDataset.from_episodes(episodes)  # no metadata: which collector is unknown
    with pytest.raises(ValueError, match="fit the behaviour"):
        collector_behaviour_probs(log)


def test_fitted_behaviour_and_the_wis_interval():
    log = collect_dataset("CartPole-v1", episodes=20, random_fraction=0.7, seed=0)
    mu, agent = fitted_behaviour_probs(log, steps=300, seed=0, hidden=(32,))
    known = collector_behaviour_probs(log)
    assert mu.shape == known.shape and bool((mu >= 1e-3).all() and (mu <= 1).all())
    assert float((mu - known).abs().mean()) < 0.15  # BC on 20 episodes recovers the 0.35 / 0.65 split roughly
    soft = policy_from_agent(agent, temperature=1.0)
    est = per_decision_wis(soft, known, log, gamma=0.99, bootstrap=64)
    assert est.ci_low <= est.value <= est.ci_high and 0 < est.ess <= log.n_episodes


def test_continuous_agents_as_target_policies(capsys):
    rng = np.random.default_rng(0)
    episodes = [{"observations": rng.standard_normal((4, 3)).astype(np.float32),
                 "actions": rng.uniform(-1, 1, (3, 2)).astype(np.float32), "rewards": rng.standard_normal(3),
                 "terminations": np.array([False, False, True]), "truncations": np.zeros(3, dtype=bool)}
                for _ in range(6)]
    log = OfflineDataset.from_episodes(episodes)
    bc = BehavioralCloning(3, action_dim=2)
    iql = IQLContinuousAgent(3, 2)
    for agent in (bc, iql):
        policy = policy_from_agent(agent)
        assert not policy.discrete and policy.actions(log.observations).shape == (len(log), 2)
    est = fit_fqe(policy_from_agent(iql), log, FQEConfig(steps=30, log_every=10, bootstrap=20), progress=True)
    assert math.isfinite(est.value) and est.steps == 30 and len(est.td_loss_curve) == 3
    assert "FQE" in capsys.readouterr().err  # the progress bar
    assert math.isfinite(own_initial_q(iql, log)) and math.isfinite(heldout_td_error(iql, log, 0.99))
    assert math.isfinite(action_log_likelihood(bc, log)["log_likelihood"])
    with pytest.raises(ValueError, match="discrete actions"):
        per_decision_wis(policy_from_agent(iql), torch.ones(len(log)), log, 0.99)
