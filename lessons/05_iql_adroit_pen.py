# %% [markdown]
# # Lesson 5 — IQL on the Adroit hand pen (continuous control, Minari)
#
# A 24-joint robot hand must spin a pen to a target orientation (gymnasium-robotics `AdroitHandPen-v1`,
# MuJoCo). We never touch the robot: we learn from 25 recorded demonstrations (Minari's
# `D4RL/pen/human-v2`) with continuous-action Implicit Q-Learning, following Minari's TorchRL IQL tutorial
# step by step, but with this package's own from-scratch parts:
#
# 1. the environment the data was recorded in,
# 2. the replay buffer (float32 tensors, batches sampled without replacement),
# 3. the three IQL losses (V by expectile regression on the target Q, Q by TD on V(s'), the actor by
#    advantage-weighted log-likelihood),
# 4. training with the shared loop, and the curves,
# 5. the final score on the scale the field uses (D4RL-normalized, x100), and a rendered episode.
#
# Run it as `offline-rl lesson 5 --dataset ID [--minari-path DIR]` (default `D4RL/pen/human-v2`, downloaded
# when online). Offline, point it at a local stand-in, e.g.
# `offline-rl lesson 5 --dataset dapg/pen/expert-25ep-v0 --minari-path ../shared/data/minari`.
# `--quick` with no dataset generates a tiny pen dataset on the fly (the pipeline, not the score).

# %%
import argparse
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from offline_rl import plotting
from offline_rl.algos.iql_continuous import make_agent
from offline_rl.collect import make_tiny_pen_dataset
from offline_rl.course import LessonReport, lesson_args
from offline_rl.data import DatasetNotFoundError, DatasetSpec, OfflineDataset, PackedSampler
from offline_rl.evaluation import evaluate
from offline_rl.training import eval_seed, train

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(5, quick=QUICK)
report = LessonReport(args)
extra = argparse.ArgumentParser()
extra.add_argument("--dataset", default=None, help="Minari dataset id (default D4RL/pen/human-v2)")
extra.add_argument("--minari-path", default=None, help="folder of local Minari datasets")
extra.add_argument("--preset", default="tutorial", choices=["tutorial", "corl"])
extra.add_argument("--steps", type=int, default=None, help="training iterations (default 50,000; quick 300)")
argv = [] if "ipykernel" in sys.modules else sys.argv[1:]
opts, _ = extra.parse_known_args(argv)
os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering

STEPS = opts.steps or (300 if args.quick else 50_000)
EVAL_EVERY = max(STEPS // 3, 1) if args.quick else 1000
EVAL_EPISODES = 2 if args.quick else 20
FINAL_EPISODES = 4 if args.quick else 100

# %% [markdown]
# ## 1. The data and the environment it was recorded in
# The dataset records its environment (`recover_environment`), *including the episode length*. That
# matters: Minari's D4RL pen datasets use 100-step episodes, while `gym.make("AdroitHandPen-v1")` gives
# gymnasium-robotics' 200. The tutorial evaluated on 200-step episodes (raw return 1872.69); the D4RL
# normalized score assumes 100. We evaluate in the dataset's environment and report the length used.

# %%
dataset_id, minari_path, source = opts.dataset, opts.minari_path, "given with --dataset"
if dataset_id is None:
    try:
        ds = OfflineDataset.from_minari("D4RL/pen/human-v2", minari_path=minari_path, device=args.torch_device)
        dataset_id, source = "D4RL/pen/human-v2", "the tutorial's dataset"
    except DatasetNotFoundError as e:
        if not args.quick:
            print(f"D4RL/pen/human-v2 is not available here and no --dataset was given.\n{e}\n"
                  "Run: offline-rl lesson 5 --dataset dapg/pen/expert-25ep-v0 --minari-path ../shared/data/minari",
                  file=sys.stderr)
            raise SystemExit(2) from None
        minari_path = Path(tempfile.mkdtemp(prefix="lesson5_minari_"))
        dataset_id, source = "tiny/pen/noise-v0", "generated on the fly (--quick, D4RL/pen/human-v2 not available)"
        make_tiny_pen_dataset(dataset_id, minari_path, episodes=6, steps=25, seed=args.seed)
if opts.dataset is not None or source.startswith("generated"):
    ds = OfflineDataset.from_minari(dataset_id, minari_path=minari_path, device=args.torch_device)
spec = DatasetSpec.from_dataset(ds)
print(f"dataset {dataset_id} ({source}): {ds.describe()['episodes']} episodes, {len(ds)} transitions")
env = ds.recover_environment()
print(f"environment {env.spec.id}: observations {env.observation_space.shape}, actions {env.action_space}, "
      f"episodes of {env.spec.max_episode_steps} steps")
report.add("dataset", dataset_id)
report.add("dataset_source", source)
report.add("episode_steps", env.spec.max_episode_steps)
report.add("dataset_return_mean", ds.describe()["return_mean"])
report.claim("evaluation env uses the dataset's episode length",
             env.spec.max_episode_steps == spec.max_episode_steps == ds.metadata["max_episode_steps"],
             f"recover_environment() gives {env.spec.max_episode_steps}-step episodes, as recorded with the data")
env.close()

# %% [markdown]
# ## 2. The replay buffer
# The dataset is a table of float32 tensors (the tutorial's `DoubleToFloat`). Batches of 256 are drawn
# *without replacement*: a stream of random permutations, so every transition is used once per epoch.

# %%
sampler = PackedSampler(ds, 256 if len(ds) >= 256 else 32, seed=args.seed)
print({k: tuple(getattr(sampler.sample(), k).shape) for k in ("observations", "actions", "rewards")})
sampler = PackedSampler(ds, sampler.batch_size, seed=args.seed)
n_batches = len(ds) // sampler.batch_size
seen = torch.cat([sampler.sample_indices() for _ in range(n_batches)])
report.claim("batches are drawn without replacement", len(torch.unique(seen)) == len(seen),
             f"{n_batches} batches of {sampler.batch_size}: {len(torch.unique(seen))} distinct of {len(seen)}")
report.claim("the data is float32", ds.observations.dtype == torch.float32 and ds.actions.dtype == torch.float32,
             f"observations {ds.observations.dtype}, actions {ds.actions.dtype}")

# %% [markdown]
# ## 3. The three losses, on one batch
#     L_V  = E[ L2_tau( min_i Qtarget_i(s, a) - V(s) ) ]                  expectile tau = 0.7
#     L_Q  = E[ sum_i ( r + gamma (1 - terminal) V(s') - Q_i(s, a) )^2 ]
#     L_pi = -E[ min(exp(beta (min_i Qtarget_i(s, a) - V(s))), 100) log pi(a | s) ]   beta = 3
# The actor is a tanh-Normal: u ~ N(mu(s), sigma(s)) with sigma >= 0.1, a = tanh(u); its log-probability
# subtracts log(1 - tanh(u)^2) (the change of variables). It acts with tanh(mu(s)) at evaluation.
# Each loss touches only its own network, so one backward of the sum gives the three gradients.

# %%
agent = make_agent(spec, device=args.torch_device, preset=opts.preset,
                   **({"schedule_steps": STEPS} if opts.preset == "corl" else {}))
print(agent.config)
b = sampler.sample()
m = agent.losses(b)
print(f"before training: L_V {m['loss_v'].item():.4g}, L_Q {m['loss_q'].item():.4g}, "
      f"L_pi {m['loss_pi'].item():.4g}, mean weight {m['weight_mean'].item():.3g}")

# %% [markdown]
# ## 4. Training
# The shared loop (`offline_rl.training.train`) samples, steps, logs the metrics once every 100 steps (no
# per-step synchronisation), evaluates every 1,000 iterations on 20 episodes, several environments stepped
# together with one batched policy call, and ends with 100 episodes.

# %%
res = train(agent, sampler, STEPS, eval_env=spec.make_env, eval_every=EVAL_EVERY, eval_episodes=EVAL_EPISODES,
            final_episodes=FINAL_EPISODES, seed=args.seed, log_every=min(100, max(STEPS // 10, 1)),
            ref_min_score=spec.ref_min_score, ref_max_score=spec.ref_max_score, progress=not args.quick)
log, final = res["log"], res["final"]
fig, axes = plotting.new_figure(ncols=2)
for k in ("loss_v", "loss_q", "loss_pi"):
    axes[0].plot(log["steps"], log["metrics"][k], label=k)
axes[0].set_yscale("symlog")
axes[0].set_xlabel("iteration")
axes[0].set_title("IQL losses")
axes[0].legend(fontsize=8)
axes[1].plot(log["eval_steps"], log["eval_return_mean"], marker="o")
axes[1].set_xlabel("iteration")
axes[1].set_ylabel(f"return ({spec.max_episode_steps}-step episodes)")
axes[1].set_title(f"evaluation ({EVAL_EPISODES} episodes)")
curves = plotting.save(fig, args.out / "iql_pen_curves.png")
report.figure(curves)
finite = all(math.isfinite(x) for k in ("loss_v", "loss_q", "loss_pi") for x in log["metrics"][k])
report.claim("the losses stay finite", finite, f"{len(log['steps'])} logged windows over {STEPS} iterations")
report.add("train_steps_per_s", res["train_steps_per_s"])

# %% [markdown]
# ## 5. The final score, and one rendered episode
# Normalized score = 100 (R - R_random) / (R_expert - R_random) with D4RL's pen references
# (96.26 and 3076.83, per 100-step episode). Published pen-human: BC about 71, IQL about 78 (last) /
# 106 (best) (CORL). The tutorial's 1872.69 is a *raw* return over 200-step episodes: not comparable to
# a 100-step return; we print the raw return beside it, with the episode length.

# %%
report.add("final_return_mean", final["return_mean"])
report.add("final_return_std", final["return_std"])
report.add("final_normalized_score", final.get("normalized_mean"))
report.add("final_episodes", final["episodes"])
report.add("eval_episodes_per_s", final["episodes_per_s"])
norm = final.get("normalized_mean")
print(f"final return {final['return_mean']:.1f} +- {final['return_std']:.1f} over {final['episodes']} episodes of "
      f"{spec.max_episode_steps} steps" + (f"; normalized {norm:.1f}" if norm is not None else "")
      + " (the tutorial: 1872.69 raw over 200-step episodes)")
again = evaluate(agent.policy(), spec.make_env, episodes=FINAL_EPISODES, num_envs=8,
                 seed=eval_seed(args.seed, STEPS + 1))  # the shared loop's final evaluation: 8 envs
report.claim("the final evaluation replays exactly with its seed", np.allclose(again.returns, final["returns"]),
             f"{again.mean:.2f} vs {final['return_mean']:.2f}")
real_pen = dataset_id in ("D4RL/pen/human-v2", "dapg/pen/expert-25ep-v0") and STEPS >= 50_000
if real_pen and norm is not None:
    report.claim("IQL reaches a normalized score of at least 70", norm >= 70,
                 f"{norm:.1f} after {STEPS} iterations on {dataset_id} ({final['episodes']} episodes)")

try:
    from offline_rl.video import record_episode_with_return

    video, ret, n = record_episode_with_return(agent.policy(), spec, args.out / "iql_pen_episode.gif", seed=args.seed,
                                               width=200 if args.quick else 320, height=200 if args.quick else 320)
    report.figure(video)
    one = evaluate(agent.policy(), spec.make_env, episodes=1, num_envs=1, seed=args.seed)
    report.claim("the rendered episode is the evaluated one", abs(one.mean - ret) < 1e-6 * max(1.0, abs(ret)),
                 f"rendered return {ret:.2f} over {n} steps, evaluate() {one.mean:.2f}")
except (RuntimeError, ValueError) as e:  # no OpenGL (or no MP4 writer) here: say so, do not fail
    print(f"no video: {e}")
    report.add("video_error", str(e))

report.save()
