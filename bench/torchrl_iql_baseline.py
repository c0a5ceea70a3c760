"""The reference stack: IQL on the Adroit pen with TorchRL 0.15, as Minari's TorchRL IQL tutorial builds it.

Written from the tutorial's description (not its text): a `MinariExperienceReplay` replay buffer
(SamplerWithoutReplacement, DoubleToFloat) of the Minari dataset, a `GymEnv("AdroitHandPen-v1")`
evaluation env (gymnasium-robotics' default 200-step TimeLimit, DoubleToFloat), TorchRL's `IQLLoss` with
an MLP [128, 128] tanh-Normal actor (NormalParamExtractor, scale lower bound 0.1), a Q and a V MLP (all
ReLU: TorchRL's `MLP` defaults to Tanh, while the tutorial and our preset use ReLU),
temperature 3, expectile 0.7, l2 loss, gamma 0.99, `SoftUpdate(tau=0.005)`, one Adam (3e-4) over all,
batch 256, and an evaluation that rolls the deterministic policy out one episode at a time.

    python bench/torchrl_iql_baseline.py --dataset dapg/pen/expert-25ep-v0 \
        --minari-path ../shared/data/minari --steps 50000 --eval-every 1000 --eval-episodes 20 \
        --final-episodes 100 --json out.json

Needs the `bench` extra (torchrl==0.15.0, tensordict==0.15.7). Prints and writes iterations/s, evaluation
episodes/s and env steps/s, the wall time of the whole protocol, and the final return.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import torch


def build(dataset_id: str, minari_path: str | None, root: str, episode_steps: int | None, seed: int):
    """The tutorial's replay buffer, env, actor and loss."""
    import gymnasium_robotics  # noqa: F401 - registers AdroitHandPen-v1
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.data.datasets.minari_data import MinariExperienceReplay
    from torchrl.data.replay_buffers import SamplerWithoutReplacement
    from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import IQLLoss, SoftUpdate

    if minari_path is not None:
        os.environ["MINARI_DATASETS_PATH"] = str(Path(minari_path).resolve())
    replay_buffer = MinariExperienceReplay(
        dataset_id, batch_size=256, root=root, sampler=SamplerWithoutReplacement(), transform=DoubleToFloat(),
        download=minari_path is None, load_from_local_minari=minari_path is not None)

    kwargs = {} if episode_steps is None else {"max_episode_steps": episode_steps}
    env = TransformedEnv(GymEnv("AdroitHandPen-v1", **kwargs), DoubleToFloat())
    env.set_seed(seed)
    obs_dim = env.observation_spec["observation"].shape[-1]
    action_spec = env.action_spec
    act_dim = action_spec.shape[-1]

    relu = {"num_cells": [128, 128], "activation_class": torch.nn.ReLU}  # TorchRL's MLP default would be Tanh
    actor_net = torch.nn.Sequential(MLP(in_features=obs_dim, out_features=2 * act_dim, **relu),
                                    NormalParamExtractor(scale_lb=0.1))
    actor = ProbabilisticActor(TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
                               in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
                               distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
                               return_log_prob=False)
    qvalue = ValueOperator(MLP(in_features=obs_dim + act_dim, out_features=1, **relu),
                           in_keys=["observation", "action"])
    value = ValueOperator(MLP(in_features=obs_dim, out_features=1, **relu), in_keys=["observation"])
    loss = IQLLoss(actor, qvalue, value, temperature=3.0, expectile=0.7, loss_function="l2")
    loss.make_value_estimator(gamma=0.99)
    updater = SoftUpdate(loss, tau=0.005)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)
    return replay_buffer, env, actor, loss, updater, optimizer


def evaluate(env, actor, episodes: int, max_steps: int = 1000) -> tuple[list[float], int, float]:
    """One `env.rollout` per episode with the deterministic policy; (returns, env steps, seconds)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    t0, returns, steps = time.perf_counter(), [], 0
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for _ in range(episodes):
            td = env.rollout(max_steps=max_steps, policy=actor)
            returns.append(float(td["next", "reward"].sum()))
            steps += td.shape[-1]
    return returns, steps, time.perf_counter() - t0


def run(args) -> dict:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    root = tempfile.mkdtemp(prefix="torchrl_minari_")  # TorchRL's memmap copy of the dataset goes here
    t_build = time.perf_counter()
    rb, env, actor, loss, updater, optimizer = build(args.dataset, args.minari_path, root, args.episode_steps,
                                                     args.seed)
    build_s = time.perf_counter() - t_build
    curve, train_s, eval_s, eval_eps, eval_steps = [], 0.0, 0.0, 0, 0
    t_protocol = time.perf_counter()
    t0 = time.perf_counter()
    for i in range(1, args.steps + 1):
        data = rb.sample()
        out = loss(data)
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_value"]
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        updater.step()
        if args.eval_every and i % args.eval_every == 0:
            train_s += time.perf_counter() - t0
            rets, n, s = evaluate(env, actor, args.eval_episodes)
            eval_s, eval_eps, eval_steps = eval_s + s, eval_eps + len(rets), eval_steps + n
            curve.append((i, sum(rets) / len(rets)))
            print(f"  step {i}: return {curve[-1][1]:.1f} ({i / train_s:.0f} it/s, {len(rets) / s:.2f} episodes/s)",
                  flush=True)
            t0 = time.perf_counter()
    train_s += time.perf_counter() - t0
    final = None
    if args.final_episodes:
        rets, n, s = evaluate(env, actor, args.final_episodes)
        eval_s, eval_eps, eval_steps = eval_s + s, eval_eps + len(rets), eval_steps + n
        t = torch.tensor(rets)
        final = {"return_mean": float(t.mean()), "return_std": float(t.std(unbiased=False)), "episodes": len(rets)}
    protocol_s = time.perf_counter() - t_protocol
    res = {"stack": "torchrl", "torchrl": __import__("torchrl").__version__, "dataset": args.dataset,
           "steps": args.steps, "threads": args.threads, "episode_steps": eval_steps / max(eval_eps, 1),
           "build_seconds": build_s, "train_seconds": train_s, "train_steps_per_s": args.steps / train_s,
           "eval_seconds": eval_s, "eval_episodes": eval_eps,
           "eval_episodes_per_s": eval_eps / eval_s if eval_s else None,
           "eval_steps_per_s": eval_steps / eval_s if eval_s else None,
           "protocol_seconds": protocol_s, "final": final, "curve": curve}
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", default="D4RL/pen/human-v2")
    p.add_argument("--minari-path", default=None, help="local Minari folder (else TorchRL downloads)")
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--eval-every", type=int, default=1000)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--final-episodes", type=int, default=100)
    p.add_argument("--episode-steps", type=int, default=None,
                   help="TimeLimit of the eval env (default: gymnasium-robotics' 200, as the tutorial)")
    p.add_argument("--threads", type=int, default=int(os.environ.get("OFFLINE_RL_THREADS", "1")))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="write the result here")
    args = p.parse_args(argv)
    res = run(args)
    print(json.dumps({k: v for k, v in res.items() if k != "curve"}, indent=1))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
