"""The cross-checks once run against TorchRL 0.15, without TorchRL: every loss on a batch computed by hand.

The agents are built with `hidden=()`, so each network is one linear layer whose weights are set here; the
expected losses are then plain arithmetic on two or three transitions (Python floats and `math`, no torch),
written out from the equations in each algorithm's docstring. Also: the tanh-Normal log-probability against
`torch.distributions` (a Normal pushed through a TanhTransform), and Adam against its update rule and
against `torch.optim.Adam`.
"""

from __future__ import annotations

import math

import pytest
import torch

from offline_rl.algos.bc import BCConfig, BehavioralCloning
from offline_rl.algos.cql import CQLAgent
from offline_rl.algos.iql_continuous import IQLContinuousAgent
from offline_rl.algos.iql_discrete import IQLAgent
from offline_rl.algos.naive_dqn import NaiveDQN
from offline_rl.data import Batch
from offline_rl.networks import TanhNormalActor, make_adam


def _set_linear(layer, weight, bias) -> None:
    with torch.no_grad():
        layer.weight.copy_(torch.tensor(weight, dtype=torch.float32).view_as(layer.weight))
        layer.bias.copy_(torch.tensor(bias, dtype=torch.float32).view_as(layer.bias))


def _lse(xs) -> float:
    return math.log(sum(math.exp(x) for x in xs))


# Two CartPole-like transitions with two observation features and two actions; the second one is terminal.
S = [[1.0, 2.0], [0.5, -1.0]]
A = [1, 0]
R = [1.0, -0.5]
S2 = [[3.0, 0.0], [2.0, 1.0]]
D = [0.0, 1.0]
GAMMA = 0.5


def _discrete_batch() -> Batch:
    return Batch(torch.tensor(S), torch.tensor(A), torch.tensor(R), torch.tensor(S2), torch.tensor(D))


def _q(s):  # the linear Q set below: Q(s, 0) = s0 + 0.5, Q(s, 1) = s1 - s0
    return [s[0] + 0.5, s[1] - s[0]]


def _set_q(net) -> None:
    _set_linear(net.net[0], [[1.0, 0.0], [-1.0, 1.0]], [0.5, 0.0])


def test_naive_td_loss_by_hand():
    agent = NaiveDQN(obs_dim=2, n_actions=2, hidden=(), gamma=GAMMA, normalize_obs=False)
    _set_q(agent.q)
    loss, m = agent.loss(_discrete_batch())
    # y = r + gamma * (1 - d) * max_a' Q(s', a'), Q(s', .) from the network itself (no target network)
    errs = [_q(S[i])[A[i]] - (R[i] + GAMMA * (1 - D[i]) * max(_q(S2[i]))) for i in range(2)]
    # transition 0: Q(s, 1) = 1, y = 1 + 0.5 * max(3.5, -3) = 2.75; transition 1: Q(s, 0) = 1, y = -0.5 (terminal)
    assert errs == pytest.approx([1 - 2.75, 1 - (-0.5)])
    assert loss.item() == pytest.approx(sum(e * e for e in errs) / 2, rel=1e-6)
    assert m["q_max"].item() == pytest.approx(max(max(_q(s)) for s in S))


def test_cql_loss_is_td_plus_alpha_times_logsumexp_penalty_by_hand():
    agent = CQLAgent(obs_dim=2, n_actions=2, hidden=(), gamma=GAMMA, normalize_obs=False, cql_alpha=2.0)
    _set_q(agent.q)
    _set_linear(agent.q_target.net[0], [[0.0, 1.0], [1.0, 0.0]], [0.0, 1.0])  # Q_target(s, .) = (s1, s0 + 1)
    loss, m = agent.loss(_discrete_batch())
    q_t = [[s[1], s[0] + 1.0] for s in S2]
    td = [(_q(S[i])[A[i]] - (R[i] + GAMMA * (1 - D[i]) * max(q_t[i]))) ** 2 for i in range(2)]
    penalty = [_lse(_q(S[i])) - _q(S[i])[A[i]] for i in range(2)]
    assert m["loss_td"].item() == pytest.approx(sum(td) / 2, rel=1e-6)
    assert m["loss_cql"].item() == pytest.approx(sum(penalty) / 2, rel=1e-6)
    assert loss.item() == pytest.approx(sum(td) / 2 + 2.0 * sum(penalty) / 2, rel=1e-6)


def test_discrete_iql_value_q_and_policy_losses_by_hand():
    tau, beta = 0.7, 2.0
    agent = IQLAgent(obs_dim=2, n_actions=2, hidden=(), gamma=GAMMA, normalize_obs=False, expectile=tau, beta=beta)
    _set_q(agent.q)
    _set_linear(agent.q_target.net[0], [[0.0, 1.0], [1.0, 0.0]], [0.0, 1.0])  # Q_target(s, .) = (s1, s0 + 1)
    _set_linear(agent.v[0], [[0.5, 0.5]], [0.0])  # V(s) = (s0 + s1) / 2
    _set_linear(agent.actor.net[0], [[1.0, 0.0], [0.0, 0.0]], [0.0, 0.0])  # logits (s0, 0)
    out = agent.losses(_discrete_batch())

    def v(s):
        return (s[0] + s[1]) / 2

    q_t = [[s[1], s[0] + 1.0][a] for s, a in zip(S, A)]  # target Q at the data's action
    u = [q_t[i] - v(S[i]) for i in range(2)]
    loss_v = sum((tau if x >= 0 else 1 - tau) * x * x for x in u) / 2
    loss_q = sum((_q(S[i])[A[i]] - (R[i] + GAMMA * (1 - D[i]) * v(S2[i]))) ** 2 for i in range(2)) / 2
    weights = [min(math.exp(beta * x), 100.0) for x in u]
    log_pi = [[S[i][0], 0.0][A[i]] - _lse([S[i][0], 0.0]) for i in range(2)]
    loss_pi = -sum(w * lp for w, lp in zip(weights, log_pi)) / 2
    assert out["loss_v"].item() == pytest.approx(loss_v, rel=1e-6)
    assert out["loss_q"].item() == pytest.approx(loss_q, rel=1e-6)
    assert out["loss_pi"].item() == pytest.approx(loss_pi, rel=1e-6)
    assert out["weight_mean"].item() == pytest.approx(sum(weights) / 2, rel=1e-6)


def _tanh_normal_log_prob(a: float, loc: float, scale: float) -> float:
    """log pi(a) of a = tanh(u), u ~ N(loc, scale): the Normal density at atanh(a) over |d tanh/du| = 1 - a^2."""
    u = math.atanh(a)
    return (-0.5 * ((u - loc) / scale) ** 2 - math.log(scale) - 0.5 * math.log(2 * math.pi)) - math.log(1 - a * a)


def test_continuous_iql_value_twin_q_and_policy_losses_by_hand():
    tau, beta = 0.8, 3.0
    agent = IQLContinuousAgent(obs_dim=1, action_dim=1, hidden=(), gamma=GAMMA, expectile=tau, beta=beta)
    s, a, r, s2, d = [0.5, -1.0], [0.3, -0.6], [1.0, 0.0], [1.0, 2.0], [0.0, 1.0]
    # twin critics Q1 = s + a, Q2 = s - a + 1 (online and target); V(s) = 0.5 s; actor loc = 0.2 s, raw scale 0
    for q in (agent.q, agent.q_target):
        with torch.no_grad():
            q.out.weight.copy_(torch.tensor([[[1.0], [1.0]], [[1.0], [-1.0]]]))
            q.out.bias.copy_(torch.tensor([[[0.0]], [[1.0]]]))
    _set_linear(agent.v[0], [[0.5]], [0.0])
    _set_linear(agent.actor.net[0], [[0.2], [0.0]], [0.0, 0.0])
    batch = Batch(torch.tensor(s)[:, None], torch.tensor(a)[:, None], torch.tensor(r), torch.tensor(s2)[:, None],
                  torch.tensor(d))
    out = agent.losses(batch)
    q1 = [s[i] + a[i] for i in range(2)]
    q2 = [s[i] - a[i] + 1 for i in range(2)]
    q_min = [min(x, y) for x, y in zip(q1, q2)]
    u = [q_min[i] - 0.5 * s[i] for i in range(2)]
    loss_v = sum((tau if x >= 0 else 1 - tau) * x * x for x in u) / 2
    y = [r[i] + GAMMA * (1 - d[i]) * 0.5 * s2[i] for i in range(2)]
    loss_q = sum((q1[i] - y[i]) ** 2 for i in range(2)) / 2 + sum((q2[i] - y[i]) ** 2 for i in range(2)) / 2
    scale = 0.1 + math.log(2.0)  # scale_lb + softplus(0)
    weights = [min(math.exp(beta * x), 100.0) for x in u]
    loss_pi = -sum(w * _tanh_normal_log_prob(a[i], 0.2 * s[i], scale) for i, w in enumerate(weights)) / 2
    assert out["loss_v"].item() == pytest.approx(loss_v, rel=1e-6)
    assert out["loss_q"].item() == pytest.approx(loss_q, rel=1e-6)
    assert out["loss_pi"].item() == pytest.approx(loss_pi, rel=1e-5)
    assert out["q_data_max"].item() == pytest.approx(max(q1 + q2))


def test_bc_losses_by_hand():
    disc = BehavioralCloning(2, n_actions=2, config=BCConfig(hidden=()))
    _set_linear(disc.actor.net[0], [[1.0, 0.0], [0.0, 1.0]], [0.0, 0.0])  # logits = s
    loss, m = disc.loss(_discrete_batch())
    ce = [-(S[i][A[i]] - _lse(S[i])) for i in range(2)]
    assert loss.item() == pytest.approx(sum(ce) / 2, rel=1e-6)
    assert m["action_accuracy"].item() == 1.0  # argmax(1, 2) = 1 = a_0 and argmax(0.5, -1) = 0 = a_1

    cont = BehavioralCloning(1, action_dim=1, config=BCConfig(hidden=()))
    _set_linear(cont.actor.net[0], [[0.2], [0.0]], [0.0, 0.0])
    s, a = [0.5, -1.0], [0.3, -0.6]
    batch = Batch(torch.tensor(s)[:, None], torch.tensor(a)[:, None], torch.zeros(2), torch.zeros(2, 1), torch.zeros(2))
    loss, m = cont.loss(batch)
    scale = 0.1 + math.log(2.0)
    assert loss.item() == pytest.approx(-sum(_tanh_normal_log_prob(a[i], 0.2 * s[i], scale) for i in range(2)) / 2,
                                        rel=1e-5)
    assert m["action_mse"].item() == pytest.approx(sum((math.tanh(0.2 * s[i]) - a[i]) ** 2 for i in range(2)) / 2,
                                                   rel=1e-5)


def test_tanh_normal_log_prob_equals_torch_distributions():
    from torch.distributions import Normal, TanhTransform, TransformedDistribution

    torch.manual_seed(0)
    actor = TanhNormalActor(4, 3, hidden=(16,), scale_lb=0.1).double()
    obs = torch.randn(64, 4, dtype=torch.float64)
    loc, scale = actor.distribution(obs)
    dist = TransformedDistribution(Normal(loc, scale), [TanhTransform()])
    actions = torch.tanh(loc + scale * torch.randn_like(loc)).clamp(-0.995, 0.995)
    expected = dist.log_prob(actions).sum(-1)
    assert torch.allclose(actor.log_prob(obs, actions), expected, atol=1e-8, rtol=1e-8)
    # ... and its deterministic action is the distribution's tanh(loc) (the mode of the pre-tanh Normal).
    assert torch.allclose(actor.act(obs), torch.tanh(loc))


def test_one_fused_adam_step_follows_the_update_rule_and_torch_optim_adam():
    torch.manual_seed(0)
    p0 = torch.randn(5, 3)
    grads = [torch.randn(5, 3) for _ in range(3)]
    lr, (b1, b2), eps = 1e-2, (0.9, 0.999), 1e-8
    ours = p0.clone().requires_grad_(True)
    theirs = p0.clone().requires_grad_(True)
    opt_ours = make_adam([ours], lr=lr)  # what every agent uses (fused)
    opt_theirs = torch.optim.Adam([theirs], lr=lr, foreach=False, fused=False)
    assert opt_ours.defaults.get("fused") is True
    m = torch.zeros_like(p0)
    v = torch.zeros_like(p0)
    hand = p0.clone()
    for t, g in enumerate(grads, start=1):
        for p, opt in ((ours, opt_ours), (theirs, opt_theirs)):
            p.grad = g.clone()
            opt.step()
        # Adam: m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2;  p -= lr * m_hat / (sqrt(v_hat) + eps)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        hand = hand - lr * (m / (1 - b1 ** t)) / ((v / (1 - b2 ** t)).sqrt() + eps)
        assert torch.allclose(ours.detach(), hand, atol=1e-7), t
        assert torch.allclose(theirs.detach(), hand, atol=1e-7), t
    # after the first step every element moved by ~lr against its gradient's sign (m_hat / sqrt(v_hat) = sign g)
    one = p0.clone().requires_grad_(True)
    opt = make_adam([one], lr=lr)
    one.grad = grads[0].clone()
    opt.step()
    assert torch.allclose(one.detach(), p0 - lr * grads[0].sign(), atol=1e-6)
