"""FQE of K policies at once (offline_rl.ope.stacked_fqe): each stacked estimate equals fit_fqe's for that policy
(discrete and continuous logs), the tabular chain's exact values for two policies at once, a diverging policy
that leaves the others as they are, and the errors that name the wrong policy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_ope import CHAIN_LENGTH, GAMMA, POLICIES, TABULAR_FQE, covering_chain_log, exact_values

from offline_rl.course.cartpole import dataset as cartpole_dataset
from offline_rl.data import OfflineDataset
from offline_rl.gridworld import ChainEnv
from offline_rl.ope import (
    ContinuousPolicy,
    DiscretePolicy,
    FQEConfig,
    fit_fqe,
    fit_fqe_stacked,
    greedy_probs,
    softened_probs,
    tabular_policy,
)
from offline_rl.ope.stacked_fqe import diverged_note

RTOL = 1e-4  # float32 round-off of 100 steps: a batched matmul sums in another order than nn.Linear's


def assert_same_estimate(stacked, single, what: str) -> None:
    """Two FQEEstimates agree to round-off: value, interval, initial values, the whole TD loss curve, the Q."""
    np.testing.assert_allclose(stacked.initial_values, single.initial_values, rtol=RTOL, atol=1e-4, err_msg=what)
    assert stacked.value == pytest.approx(single.value, rel=RTOL, abs=1e-4), what
    assert stacked.ci_low == pytest.approx(single.ci_low, rel=RTOL, abs=1e-4), what
    assert stacked.ci_high == pytest.approx(single.ci_high, rel=RTOL, abs=1e-4), what
    assert [s for s, _ in stacked.td_loss_curve] == [s for s, _ in single.td_loss_curve], what
    np.testing.assert_allclose([v for _, v in stacked.td_loss_curve], [v for _, v in single.td_loss_curve],
                               rtol=RTOL, atol=1e-6, err_msg=what)
    assert stacked.steps == single.steps and stacked.diverged_at is None, what


def cartpole_policies() -> list[DiscretePolicy]:
    """Three distinct CartPole policies: a greedy heuristic, a softened linear one, the uniform one."""
    weights = torch.tensor([[0.0, 0.0], [0.0, 1.0], [-2.0, 2.0], [0.0, 1.0]])

    def heuristic(obs: torch.Tensor) -> torch.Tensor:  # push towards the side the pole falls to
        return greedy_probs((obs[:, 2] + 0.5 * obs[:, 3] > 0).long(), 2)

    return [DiscretePolicy(heuristic, 2, "heuristic (greedy)"),
            DiscretePolicy(lambda obs: softened_probs(obs @ weights, 0.5), 2, "linear (softmax, T=0.5)"),
            DiscretePolicy(lambda obs: torch.full((obs.shape[0], 2), 0.5), 2, "uniform")]


# fit_fqe's stability options, all on: LayerNorm in Q, targets clipped to the log's value bounds, Q fitted in
# scaled units, and a gradient-norm clip small enough to act (each copy clipped by its own norm)
STABILITY = dict(layer_norm=True, clip_target=True, reward_scale=0.1, max_grad_norm=0.5)


@pytest.mark.parametrize("options", [{}, STABILITY], ids=["defaults", "stability_options"])
def test_stacked_equals_fit_fqe_on_cartpole(options):
    log = cartpole_dataset(seed=0, episodes=12)
    config = FQEConfig(steps=100, log_every=25, bootstrap=200, **options)
    policies = cartpole_policies()
    random_state = torch.random.get_rng_state()
    estimates = fit_fqe_stacked(policies, log, config, progress=False)
    assert torch.equal(torch.random.get_rng_state(), random_state)  # the caller's random stream is left alone
    assert len(estimates) == len(policies)
    obs = log.observations[:64]
    for policy, est in zip(policies, estimates):
        single = fit_fqe(policy, log, config, progress=False)
        assert_same_estimate(est, single, policy.name)
        torch.testing.assert_close(est.q_function.q_all(obs), single.q_function.q_all(obs), rtol=RTOL, atol=1e-4)
    values = [e.value for e in estimates]
    assert len({round(v, 3) for v in values}) == 3  # a real test: three policies, three different values


def test_stacked_fqe_equals_exact_policy_evaluation_on_the_chain():
    env = ChainEnv(CHAIN_LENGTH)
    log = covering_chain_log(env)
    names = list(POLICIES)
    policies = [tabular_policy(torch.tensor(POLICIES[n]), n) for n in names]
    estimates = fit_fqe_stacked(policies, log, FQEConfig(batch_size=len(log), **TABULAR_FQE), progress=False)
    start_states = log.observations[log.episode_starts].argmax(-1).numpy()
    for name, est in zip(names, estimates):
        exact = exact_values(env, POLICIES[name], GAMMA)[start_states]
        np.testing.assert_allclose(est.initial_values, exact, atol=1e-3, err_msg=name)
        assert est.value == pytest.approx(exact.mean(), abs=1e-3)
        assert est.ci_low <= est.value <= est.ci_high
    assert abs(estimates[0].value - estimates[1].value) > 0.1  # the two policies' values differ


def continuous_log(episodes: int = 30, seed: int = 0) -> OfflineDataset:
    """Three-step episodes of a 2-d state and a 1-d action: s' = s + a, reward -|s'|, ending at the third step."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(episodes):
        obs = [rng.normal(size=2)]
        actions = rng.uniform(-1, 1, (3, 1))
        for a in actions:
            obs.append(obs[-1] + a[0])
        obs = np.stack(obs).astype(np.float32)
        out.append({"observations": obs, "actions": actions.astype(np.float32),
                    "rewards": -np.abs(obs[1:]).sum(-1), "terminations": np.array([False, False, True]),
                    "truncations": np.array([False, False, False])})
    return OfflineDataset.from_episodes(out)


def continuous_policies() -> list[ContinuousPolicy]:
    return [ContinuousPolicy(lambda obs: torch.zeros(obs.shape[0], 1), 1, "still"),
            ContinuousPolicy(lambda obs: torch.tanh(-obs[:, :1]), 1, "back to 0")]


@pytest.mark.parametrize("options", [{}, STABILITY], ids=["defaults", "stability_options"])
def test_stacked_equals_fit_fqe_on_continuous_actions(options):
    log = continuous_log()
    config = FQEConfig(steps=100, log_every=20, batch_size=32, hidden=(32, 32), bootstrap=100, **options)
    policies = continuous_policies()
    estimates = fit_fqe_stacked(policies, log, config, progress=False)
    for policy, est in zip(policies, estimates):
        assert_same_estimate(est, fit_fqe(policy, log, config, progress=False), policy.name)
    assert estimates[0].value != pytest.approx(estimates[1].value, abs=1e-3)


def test_one_diverging_policy_leaves_the_others_as_they_are():
    log = continuous_log()
    config = FQEConfig(steps=60, log_every=20, batch_size=32, hidden=(16,), bootstrap=50)
    still, back = continuous_policies()
    huge = ContinuousPolicy(lambda obs: torch.full((obs.shape[0], 1), 1e30), 1, "huge")  # finite, but Q' -> inf
    with pytest.raises(FloatingPointError):
        fit_fqe(huge, log, config, progress=False)
    estimates = fit_fqe_stacked([still, huge, back], log, config, progress=False)
    diverged = estimates[1]
    assert diverged.diverged_at == 20 and math.isnan(diverged.value) and diverged.q_function is None
    assert np.isnan(diverged.initial_values).all() and not math.isfinite(diverged.td_loss_curve[-1][1])
    assert len(diverged.td_loss_curve) == 1  # its curve stops where it diverged
    for policy, est in ((still, estimates[0]), (back, estimates[2])):
        assert_same_estimate(est, fit_fqe(policy, log, config, progress=False), policy.name)
    note = diverged_note(estimates, [still, huge, back])
    assert "policy 1 (huge) at step 20" in note and "still" not in note


def test_progress_bar_shows_the_mean_td_loss(capsys):
    log = continuous_log(episodes=5)
    fit_fqe_stacked(continuous_policies(), log, FQEConfig(steps=20, log_every=10, hidden=(8,), bootstrap=0))
    err = capsys.readouterr().err
    assert "FQE x2" in err and "td_loss=" in err and "20/20" in err


def test_clear_errors_name_the_wrong_policy():
    env = ChainEnv(CHAIN_LENGTH)
    log = covering_chain_log(env)
    quick = FQEConfig(steps=1, bootstrap=0)
    good = tabular_policy(torch.tensor(POLICIES["stochastic"]), "stochastic")
    with pytest.raises(ValueError, match="no policies to evaluate"):
        fit_fqe_stacked([], log, quick, progress=False)
    continuous = ContinuousPolicy(lambda obs: torch.zeros(obs.shape[0], 1), 1, "a continuous one")
    with pytest.raises(ValueError, match=r"policy 1 \(a continuous one\).*continuous actions"):
        fit_fqe_stacked([good, continuous], log, quick, progress=False)
    nan = DiscretePolicy(lambda obs: torch.full((obs.shape[0], 2), float("nan")), 2, "nan policy")
    with pytest.raises(ValueError, match=r"policy 2 \(nan policy\).*NaN"):
        fit_fqe_stacked([good, good, nan], log, quick, progress=False)
    with pytest.raises(ValueError, match=r"policy 0 \(object\).*not a TargetPolicy"):
        fit_fqe_stacked([object()], log, quick, progress=False)
    empty = log.episodes_where(torch.zeros(log.n_episodes, dtype=torch.bool))
    with pytest.raises(ValueError, match="the log is empty"):
        fit_fqe_stacked([good], empty, quick, progress=False)


def test_polyak_of_parameter_lists_records_no_graph():
    """The stacked Polyak step must not chain the targets into autograd's graph (memory grew ~2 MB a step when
    it did): after it, the targets are leaves without a grad_fn and need no gradient."""
    from offline_rl.networks import polyak_update_tensors

    online = [torch.randn(3, 4, requires_grad=True)]
    (online[0] * 2).sum().backward()
    targets = [online[0].detach().clone().zero_()]
    polyak_update_tensors(targets, online, 0.5)
    assert targets[0].grad_fn is None and not targets[0].requires_grad
    assert torch.allclose(targets[0], 0.5 * online[0].detach())
