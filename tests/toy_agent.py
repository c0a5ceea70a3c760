"""A minimal agent for testing the shared training loop (a softmax classifier with dropout)."""

from __future__ import annotations

import sys
from dataclasses import dataclass

import torch

from offline_rl.evaluation import TorchPolicy


@dataclass
class ToyConfig:
    batch_size: int = 32
    lr: float = 1e-2
    blow_up_at: int = -1  # multiply the loss by 1e39 from this step on (overflow in float32)


class ToyAgent:
    def __init__(self, obs_dim: int, n_actions: int, **overrides):
        self.config = ToyConfig(**overrides)
        self.net = torch.nn.Sequential(torch.nn.Linear(obs_dim, 16), torch.nn.Dropout(0.2), torch.nn.Tanh(),
                                       torch.nn.Linear(16, n_actions))
        self.opt = torch.optim.Adam(self.net.parameters(), lr=self.config.lr)
        self.steps = 0

    def train_step(self, batch):
        self.net.train()
        self.steps += 1
        logits = self.net(batch.observations)
        loss = torch.nn.functional.cross_entropy(logits, batch.actions)
        if 0 <= self.config.blow_up_at <= self.steps:
            loss = loss * 1e39
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return {"loss_ce": loss.detach(), "q_max": logits.detach().max()}

    def policy(self):
        self.net.eval()
        return TorchPolicy(lambda x: self.net(x).argmax(-1))

    def state_dict(self):
        return {"net": self.net.state_dict(), "opt": self.opt.state_dict(), "steps": self.steps}

    def load_state_dict(self, d):
        self.net.load_state_dict(d["net"])
        self.opt.load_state_dict(d["opt"])
        self.steps = d["steps"]


def make_run(seed: int = 0, **overrides):
    from offline_rl.collect import collect_dataset
    from offline_rl.data import DatasetSpec, EpochSampler
    from offline_rl.utils import seed_everything

    seed_everything(seed)
    ds = collect_dataset("CartPole-v1", episodes=10, seed=seed)
    spec = DatasetSpec.from_dataset(ds)
    agent = ToyAgent(spec.obs_dim, spec.n_actions, **overrides)
    return agent, EpochSampler(ds, agent.config.batch_size, seed=seed), spec


if __name__ == "__main__":  # python toy_agent.py OUT STEPS [--resume]: used by the kill/resume tests
    from offline_rl.training import TrainingInterrupted, train

    out, steps = sys.argv[1], int(sys.argv[2])
    agent, sampler, spec = make_run()
    try:
        train(agent, sampler, steps, out_dir=out, checkpoint_every=50, log_every=10, resume="--resume" in sys.argv,
              eval_env=spec.make_env, eval_every=100, eval_episodes=2, progress=False,
              on_log=lambda step, m: print(f"step {step}", flush=True))
    except TrainingInterrupted as e:
        print(f"interrupted: {e}", flush=True)
        sys.exit(130)
