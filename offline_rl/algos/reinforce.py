"""REINFORCE with a learned baseline: the small *online* policy-gradient trainer that makes the experts.

Lesson 0 needs a CartPole-v1 expert to clone. This file trains one from scratch in well under a minute
on one CPU core:

    grad J = E[ sum_t grad log pi(a_t | s_t) * A_t ],    A_t = G_t - V(s_t),    G_t = sum_k gamma^k r_(t+k)

- `num_envs` episodes are played together in gymnasium's NumPy-vectorised CartPole (one policy call per
  time step for all of them), so an update sees a batch of whole episodes;
- G_t is the reward-to-go; at a *time-out* (500 steps, truncation, not a failure) it is bootstrapped
  with V(s_T), because the pole was still up and the state had a future;
- the baseline V(s) is a small MLP fitted to G_t (MSE); the advantages are normalised to mean 0, std 1
  over the batch, which makes one learning rate fit every stage of training;
- training stops when the greedy policy (argmax) averages `stop_return` over `check_episodes`
  evaluation episodes (their own seeds), or at `max_iterations` / `time_budget_s`.

This is not an offline algorithm (it is not in the `offline-rl train` registry); it only makes data.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn

from offline_rl.checkpoints import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from offline_rl.evaluation import EvalResult, TorchPolicy, evaluate
from offline_rl.networks import CategoricalActor, mlp
from offline_rl.utils import get_device, seed_everything


@dataclass
class ReinforceConfig:
    """Every hyper-parameter of the trainer."""

    env_id: str = "CartPole-v1"
    num_envs: int = 16  # episodes per update, stepped together
    max_episode_steps: int = 500
    hidden: tuple[int, ...] = (64, 64)
    lr: float = 3e-3  # Adam, policy
    value_lr: float = 3e-3  # Adam, baseline
    value_steps: int = 5  # baseline regression steps per batch
    gamma: float = 0.99
    entropy_coef: float = 0.0
    max_iterations: int = 400
    time_budget_s: float = 180.0
    stop_return: float = 495.0  # stop once the greedy policy averages this on the check episodes...
    check_every: int = 5  # ...checked every few updates, once the batch return passes check_from
    check_from: float = 300.0
    check_episodes: int = 20
    seed: int = 0


@dataclass
class ReinforceResult:
    actor: CategoricalActor
    config: ReinforceConfig
    iterations: int
    seconds: float
    env_steps: int
    batch_returns: list[float] = field(default_factory=list)  # mean return of each update's episodes
    checks: list[tuple[int, float]] = field(default_factory=list)  # (iteration, greedy check return)

    def policy(self, device: str | torch.device = "cpu") -> TorchPolicy:
        """The greedy (argmax) expert policy."""
        actor = self.actor.to(device).eval()
        return TorchPolicy(lambda x: actor(x).argmax(-1), device=device)


class Reinforce:
    """A categorical policy and a value baseline for a discrete-action gymnasium environment."""

    def __init__(self, config: ReinforceConfig, device: str | torch.device | None = None):
        self.config = config
        self.device = get_device(device)
        seed_everything(config.seed)
        self.envs = gym.make_vec(config.env_id, num_envs=config.num_envs, vectorization_mode="vector_entry_point",
                                 max_episode_steps=config.max_episode_steps)
        obs_dim = int(np.prod(self.envs.single_observation_space.shape))
        n_actions = int(self.envs.single_action_space.n)
        self.actor = CategoricalActor(obs_dim, n_actions, config.hidden).to(self.device)
        self.value = mlp(obs_dim, 1, config.hidden, activation=nn.Tanh).to(self.device)
        self.opt = torch.optim.Adam(self.actor.parameters(), lr=config.lr)
        self.value_opt = torch.optim.Adam(self.value.parameters(), lr=config.value_lr)
        self.generator = torch.Generator(device=self.device).manual_seed(config.seed)
        self._reset_seed = config.seed * 7919

    # ------------------------------------------------------------------ one batch of episodes
    @torch.no_grad()
    def collect(self) -> dict[str, torch.Tensor]:
        """Play `num_envs` episodes to their end; tensors of shape (T, N) (obs: (T, N, obs_dim))."""
        cfg, n = self.config, self.config.num_envs
        obs, _ = self.envs.reset(seed=self._reset_seed)
        self._reset_seed += n
        T = cfg.max_episode_steps
        obs_buf = torch.zeros(T, n, obs.shape[-1], device=self.device)
        act_buf = torch.zeros(T, n, dtype=torch.long, device=self.device)
        alive = torch.zeros(T, n, device=self.device)
        running = np.ones(n, dtype=bool)
        truncated_at = torch.full((n,), -1, dtype=torch.long)
        final_obs = torch.zeros(n, obs.shape[-1])
        for t in range(T):
            o = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            probs = torch.softmax(self.actor(o), -1)
            a = torch.multinomial(probs, 1, generator=self.generator).squeeze(-1)
            obs_buf[t], act_buf[t] = o, a
            alive[t] = torch.as_tensor(running, dtype=torch.float32, device=self.device)
            obs, _, term, trunc, _ = self.envs.step(a.cpu().numpy())
            cut = running & trunc & ~term
            if cut.any():  # remember where each time-out happened, to bootstrap from V(s_T)
                idx = np.flatnonzero(cut)
                truncated_at[idx] = t
                final_obs[idx] = torch.as_tensor(obs[idx], dtype=torch.float32)
            running &= ~(term | trunc)  # the next step of a finished env is gymnasium's autoreset: ignored
            if not running.any():
                break
        steps = t + 1
        return {"obs": obs_buf[:steps], "actions": act_buf[:steps], "alive": alive[:steps],
                "truncated_at": truncated_at.to(self.device), "final_obs": final_obs.to(self.device)}

    def reward_to_go(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """G_t = r_t + gamma * G_(t+1) (r = 1 per alive step), with G_T = V(s_T) after a time-out."""
        alive, gamma = batch["alive"], self.config.gamma
        T, n = alive.shape
        with torch.no_grad():
            boot = self.value(batch["final_obs"]).squeeze(-1) * (batch["truncated_at"] >= 0)
        g = torch.zeros(T, n, device=self.device)
        acc = boot
        for t in range(T - 1, -1, -1):  # a scan over time, all episodes at once
            acc = alive[t] * (1.0 + gamma * acc)
            g[t] = acc
        return g

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One policy-gradient step and `value_steps` baseline steps on a batch of whole episodes."""
        cfg = self.config
        mask = batch["alive"].bool()
        obs, actions = batch["obs"][mask], batch["actions"][mask]
        returns = self.reward_to_go(batch)[mask]
        scale = 1.0 / (1.0 - cfg.gamma)  # V regresses G / scale, which lies in [0, 1]
        with torch.no_grad():
            adv = returns - scale * self.value(obs).squeeze(-1)
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        logits = self.actor(obs)
        logp_all = torch.log_softmax(logits, -1)
        logp = logp_all.gather(-1, actions.view(-1, 1)).squeeze(-1)
        entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
        loss = -(logp * adv).mean() - cfg.entropy_coef * entropy
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        for _ in range(cfg.value_steps):
            v_loss = (self.value(obs).squeeze(-1) - returns / scale).pow(2).mean()
            self.value_opt.zero_grad(set_to_none=True)
            v_loss.backward()
            self.value_opt.step()
        episode_return = batch["alive"].sum(0).mean()
        return {"loss_pi": loss.detach(), "loss_v": v_loss.detach(), "entropy": entropy.detach(),
                "return_mean": episode_return}

    def policy(self) -> TorchPolicy:
        actor = self.actor
        return TorchPolicy(lambda x: actor(x).argmax(-1), device=self.device)

    def check(self, episodes: int, seed: int) -> EvalResult:
        return evaluate(self.policy(), lambda: gym.make(self.config.env_id,
                                                        max_episode_steps=self.config.max_episode_steps),
                        episodes=episodes, num_envs=min(episodes, 10), seed=seed)

    # ------------------------------------------------------------------ the loop
    def train(self, verbose: bool = False) -> ReinforceResult:
        cfg = self.config
        t0 = time.perf_counter()
        batch_returns, checks, env_steps = [], [], 0
        it = 0
        for it in range(1, cfg.max_iterations + 1):
            batch = self.collect()
            env_steps += int(batch["alive"].sum())
            m = self.update(batch)
            ret = float(m["return_mean"])  # one sync per update (an update is a whole batch of episodes)
            batch_returns.append(ret)
            if verbose and it % 10 == 0:
                print(f"  reinforce it {it:4d}  batch return {ret:6.1f}  ({time.perf_counter() - t0:.1f}s)")
            if ret >= cfg.check_from and it % cfg.check_every == 0:
                res = self.check(cfg.check_episodes, seed=10_000_000 + cfg.seed * 1000 + it)
                checks.append((it, res.mean))
                if res.mean >= cfg.stop_return:
                    break
            if time.perf_counter() - t0 > cfg.time_budget_s:
                break
        self.envs.close()
        return ReinforceResult(actor=self.actor, config=cfg, iterations=it, seconds=time.perf_counter() - t0,
                               env_steps=env_steps, batch_returns=batch_returns, checks=checks)


def train_expert(config: ReinforceConfig | None = None, device: str | torch.device | None = "cpu",
                 verbose: bool = False, **overrides: Any) -> ReinforceResult:
    """Train a REINFORCE expert (default: CartPole-v1, seed 0)."""
    config = dataclasses.replace(config or ReinforceConfig(), **overrides)
    return Reinforce(config, device).train(verbose=verbose)


def save_expert(result: ReinforceResult, path: str | Path) -> None:
    save_checkpoint(path, {"format": CHECKPOINT_FORMAT, "actor": result.actor.state_dict(),
                           "config": dataclasses.asdict(result.config), "iterations": result.iterations,
                           "seconds": result.seconds, "env_steps": result.env_steps,
                           "batch_returns": result.batch_returns, "checks": result.checks})


def load_expert(path: str | Path, device: str | torch.device = "cpu") -> ReinforceResult:
    p = load_checkpoint(path, map_location=device)
    cfg = p["config"]
    cfg["hidden"] = tuple(cfg["hidden"])
    config = ReinforceConfig(**cfg)
    env = gym.make(config.env_id)
    actor = CategoricalActor(int(np.prod(env.observation_space.shape)), int(env.action_space.n), config.hidden)
    env.close()
    actor.load_state_dict(p["actor"])
    return ReinforceResult(actor=actor.to(device), config=config, iterations=p["iterations"], seconds=p["seconds"],
                           env_steps=p["env_steps"], batch_returns=p["batch_returns"],
                           checks=[tuple(c) for c in p["checks"]])


def cached_expert(path: str | Path, device: str | torch.device = "cpu", retrain: bool = False,
                  **overrides: Any) -> tuple[ReinforceResult, bool]:
    """Load the expert stored at `path` if its config matches, else train it and store it.

    Returns (result, trained_now). The cache only saves time: a fresh checkout trains the expert.
    """
    path = Path(path)
    want = dataclasses.replace(ReinforceConfig(), **overrides)
    if path.exists() and not retrain:
        try:
            res = load_expert(path, device)
            if dataclasses.asdict(res.config) == dataclasses.asdict(want):
                return res, False
        except (ValueError, TypeError, KeyError):
            pass  # an old or corrupt cache is retrained
    res = train_expert(want, device=device)
    save_expert(res, path)
    return res, True
