import numpy as np
import pytest

from offline_rl.evaluation import evaluate, normalized_score
from offline_rl.gridworld import GridWorldEnv


class Always:
    def __init__(self, a):
        self.a = a

    def act(self, obs):
        return np.full(len(obs), self.a)


def test_exact_totals_on_a_deterministic_env():
    # From cell 20 moving right: 4 steps, reward 1 at the goal. Moving up from 0: never arrives, 7-step limit.
    res = evaluate(Always(3), lambda: GridWorldEnv(start=20), episodes=7, num_envs=3)
    np.testing.assert_array_equal(res.returns, np.ones(7))
    np.testing.assert_array_equal(res.lengths, np.full(7, 4))
    res = evaluate(Always(0), lambda: GridWorldEnv(start=0, max_steps=7, step_reward=-0.5), episodes=5, num_envs=2)
    np.testing.assert_allclose(res.returns, np.full(5, -3.5))
    np.testing.assert_array_equal(res.lengths, np.full(5, 7))


def test_episode_count_is_exact_and_independent_of_episode_lengths():
    class Alternating:  # episodes of different lengths in different envs
        def act(self, obs):
            return np.where(obs.argmax(1) % 2 == 0, 3, 1)

    for n_envs in (1, 4, 16):
        res = evaluate(Alternating(), "offline_rl/GridWorld-v0", episodes=10, num_envs=n_envs, seed=0)
        assert len(res.returns) == 10 and len(res.lengths) == 10


def test_same_seed_same_episodes():
    class Rand:
        def __init__(self):
            self.rng = np.random.default_rng(0)

        def act(self, obs):
            return (obs[:, 2] > 0).astype(int)

    a = evaluate(Rand(), "CartPole-v1", episodes=6, num_envs=3, seed=5)
    b = evaluate(Rand(), "CartPole-v1", episodes=6, num_envs=3, seed=5)
    c = evaluate(Rand(), "CartPole-v1", episodes=6, num_envs=3, seed=6)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert not np.array_equal(a.returns, c.returns)


def test_observe_hook_sees_rewards_and_episode_ends():
    class Recorder(Always):
        def reset(self, n):
            self.n, self.rewards, self.ends = n, 0.0, 0

        def observe(self, rewards, dones):
            self.rewards += rewards.sum()
            self.ends += dones.sum()

    p = Recorder(3)
    res = evaluate(p, lambda: GridWorldEnv(start=20), episodes=4, num_envs=2)
    assert p.n == 2 and p.ends == 4 and p.rewards == res.returns.sum()


def test_normalized_score():
    assert normalized_score(3076.8331017826877, 96.262799, 3076.8331017826877) == pytest.approx(100)
    assert normalized_score(96.262799, 96.262799, 3076.8331017826877) == pytest.approx(0)
    res = evaluate(Always(3), lambda: GridWorldEnv(start=20), episodes=2, ref_min_score=0.0, ref_max_score=2.0)
    np.testing.assert_allclose(res.normalized, [50.0, 50.0])


def test_normalized_score_agrees_with_minari_on_a_pen_dataset(monkeypatch):
    """The one-line formula against Minari's own `get_normalized_score`, on a dataset that carries D4RL's
    reference scores in its metadata (the shared pen stand-in; skipped where ../shared is absent)."""
    import os

    minari = pytest.importorskip("minari")
    from offline_rl.data import DatasetSpec, OfflineDataset
    from tests.conftest import SHARED

    root = os.path.join(SHARED, "minari")
    if not os.path.isdir(os.path.join(root, "dapg", "pen", "expert-25ep-v0")):
        pytest.skip("the shared pen datasets are not here")
    monkeypatch.setenv("MINARI_DATASETS_PATH", root)
    theirs = minari.load_dataset("dapg/pen/expert-25ep-v0")
    spec = DatasetSpec.from_dataset(OfflineDataset.from_minari("dapg/pen/expert-25ep-v0", minari_path=root))
    returns = np.array([-50.0, 96.262799, 1500.0, 3076.8331017826877, 4000.0])
    expected = np.asarray(minari.get_normalized_score(theirs, returns)) * 100  # Minari's is on the 0-1 scale
    np.testing.assert_allclose(normalized_score(returns, spec.ref_min_score, spec.ref_max_score), expected, rtol=1e-9)
