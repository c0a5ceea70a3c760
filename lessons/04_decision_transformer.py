# %% [markdown]
# # Lesson 4 — The Decision Transformer: RL as sequence modelling
#
# Lessons 1-3 learned a value function and fought its over-estimation off the data. The Decision
# Transformer (Chen et al., 2021) drops the value function altogether. It writes each trajectory as a
# sequence of tokens, three per step,
#
#     R_1, s_1, a_1, R_2, s_2, a_2, ...      R_t = r_t + r_{t+1} + ... + r_T   (return-to-go)
#
# and trains a GPT-style model with **causal** self-attention to predict a_t from everything up to s_t,
# by plain supervised learning (cross-entropy for CartPole's two actions):
#
#     L = E_window [ mean_t  -log pi(a_t | R_<=t, s_<=t, a_<t) ].
#
# Because the return-to-go is an *input*, we can ask for a return when acting: start with R_1 = target
# and after each reward set R_{t+1} = R_t - r_t. On data of mixed quality the same model then plays a
# poor, a medium or a good game depending on what it is asked for. What it cannot do is play better than
# anything it has seen: it imitates trajectories, and no trajectory in the data earns more than the best.
#
# Everything here comes from `offline_rl.algos.decision_transformer` (model, trajectory sampler, agent,
# acting policy); the lesson only runs it and measures. Details worth knowing:
# - returns-to-go run to the end of the *episode*, not of the sampled window, and are divided by an RTG
#   scale (for CartPole 100: the power of ten below the best return, so R/100 is in [0, 5]);
# - windows of K = 20 steps end at a uniformly drawn step; early steps are left-padded and masked, so
#   short episodes are kept;
# - CartPole's actions are *sampled* from the model's softmax when acting, as the original DT does on
#   Atari: to earn "20 to go" the data acted almost at random, and an argmax would refuse to.

# %%
from __future__ import annotations

import numpy as np
import torch

from offline_rl import plotting
from offline_rl.algos import decision_transformer as dt
from offline_rl.course import LessonReport, cartpole, lesson_args
from offline_rl.data import DatasetSpec
from offline_rl.evaluation import evaluate
from offline_rl.training import smooth, train

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(4, quick=QUICK)
report = LessonReport(args)
QUICK = args.quick
SEEDS = [args.seed + i for i in range(3)]
EPISODES_PER_FRACTION = 3 if QUICK else 10  # per random fraction; 6 fractions
STEPS = 200 if QUICK else 1000
# "small": embedding 64, 2 layers, 4 heads, context 20 (CartPole needs no more); "tiny" for --quick.
PRESET = "tiny" if QUICK else "small"
EVAL_EPISODES = 6 if QUICK else 20
TARGETS = {"low": 50.0, "medium": 200.0, "high": 500.0, "beyond (2x best)": 1000.0}
print(f"device {args.device}; {'quick' if QUICK else 'full'} run: {STEPS} steps, preset {PRESET}, seeds {SEEDS}")

# %% [markdown]
# ## Data of genuinely mixed quality
#
# The CartPole behaviour policy of `offline_rl.collect` at six random fractions, from 1.0 (uniformly
# random, return ~20) to 0.0 (the heuristic alone, return 500), concatenated. The histogram should show
# returns from ~10 to 500: room for the dial to turn.

# %%
datasets = {seed: cartpole.mixed_quality_dataset(EPISODES_PER_FRACTION, seed=seed, device=args.torch_device)
            for seed in SEEDS}
ret0 = datasets[SEEDS[0]].episode_returns().cpu().numpy()
best = {seed: float(d.episode_returns().max()) for seed, d in datasets.items()}
for seed, d in datasets.items():
    r = d.episode_returns().cpu().numpy()
    print(f"seed {seed}: {d.n_episodes} episodes, {len(d)} steps, return min {r.min():.0f} "
          f"median {np.median(r):.0f} max {r.max():.0f}")
report.add("data_return_min", float(min(d.episode_returns().min() for d in datasets.values())))
report.add("data_return_max", best)
report.add("data_episodes", datasets[SEEDS[0]].n_episodes)
report.claim("data_is_mixed", all(float(d.episode_returns().min()) < 50 and b > 300 for d, b in
                                  zip(datasets.values(), best.values())),
             "every seed's data holds episodes below 50 and above 300 (return range in data_return_*)")
fig, ax = plotting.new_figure()
ax.hist(ret0, bins=25, color="C0", alpha=0.8)
ax.set_xlabel("episode return")
ax.set_ylabel("episodes")
ax.set_title(f"Mixed CartPole data (seed {SEEDS[0]})")
report.figure(plotting.save(fig, args.out / "data_returns.png"))

# %% [markdown]
# ## Training: supervised learning on windows
#
# One seed = one dataset, one model, one sampler. `train` is the toolbox's shared loop; the agent's
# `train_step` is one AdamW step (weight decay 1e-4, linear warm-up, gradient norm clipped at 0.25) on the
# masked cross-entropy above. The loss should fall well below log 2 = 0.69 (a coin flip): the heuristic
# part of the data is predictable, the random part is not, so it does not go to zero.

# %%
agents, logs = {}, {}
for seed in SEEDS:
    torch.manual_seed(seed)
    ds = datasets[seed]
    agent = dt.make_agent(DatasetSpec.from_dataset(ds), args.torch_device, preset=PRESET, dataset=ds)
    res = train(agent, dt.make_sampler(ds, agent, seed=seed), STEPS, seed=seed, log_every=max(STEPS // 40, 5),
                progress=False)
    agents[seed], logs[seed] = agent, res["log"]
    loss = res["log"]["metrics"]["loss_action"]
    print(f"seed {seed}: loss {loss[0]:.3f} -> {loss[-1]:.3f}; {res['train_steps_per_s']:.1f} train steps/s")
report.add("config", {k: v for k, v in vars(agents[SEEDS[0]].config).items()})
report.add("train_steps", STEPS)
report.add("loss_first", [logs[s]["metrics"]["loss_action"][0] for s in SEEDS])
report.add("loss_last", [logs[s]["metrics"]["loss_action"][-1] for s in SEEDS])
report.claim("loss_falls", all(logs[s]["metrics"]["loss_action"][-1] < logs[s]["metrics"]["loss_action"][0] - 0.05
                               for s in SEEDS),
             "the action loss falls by more than 0.05 nats in every seed (loss_first -> loss_last)")
fig, ax = plotting.new_figure()
steps_axis = logs[SEEDS[0]]["steps"]
plotting.curves_with_spread(ax, steps_axis, {"action loss (cross-entropy)": np.array(
    [smooth(logs[s]["metrics"]["loss_action"], 3) for s in SEEDS])}, ylabel="loss",
    title="Decision Transformer training loss", hlines={"log 2 (coin flip)": float(np.log(2))})
report.figure(plotting.save(fig, args.out / "training_loss.png"))

# %% [markdown]
# ## Turning the dial
#
# Each trained model is evaluated at a low (50), medium (200) and high (500 = the data's best) target,
# and at twice the best (1000). The policy decrements its target by every reward, so "R_t" always says
# how much is still to come. All targets are compared on the same evaluation episodes (the same seed).
#
# What to look at: the achieved return should climb with the requested one, tracking the diagonal at
# first, and flatten at about the best return in the data: asking for 1000 gets no more than asking for
# 500.

# %%
achieved = {name: [] for name in TARGETS}  # per target: one mean per seed
episode_returns = {name: [] for name in TARGETS}
for seed in SEEDS:
    env_fn = DatasetSpec.from_dataset(datasets[seed]).make_env
    for name, g in TARGETS.items():
        r = evaluate(agents[seed].policy(target_return=g), env_fn, episodes=EVAL_EPISODES,
                     num_envs=EVAL_EPISODES, seed=50_000 + seed).returns
        achieved[name].append(float(r.mean()))
        episode_returns[name].append(r.tolist())
    print(f"seed {seed}: " + ", ".join(f"{name} {TARGETS[name]:.0f} -> {achieved[name][-1]:.0f}"
                                       for name in TARGETS))
report.add("targets", TARGETS)
report.add("achieved_return_mean_per_seed", achieved)
report.add("achieved_episode_returns", episode_returns)
report.add("eval_episodes", EVAL_EPISODES)

mean = {k: float(np.mean(v)) for k, v in achieved.items()}
per_seed = np.array([achieved[k] for k in ("low", "medium", "high")])  # (3 targets, seeds)
rises = bool(mean["low"] < mean["medium"] < mean["high"] and (per_seed[2] > per_seed[0]).all())
report.claim("higher_target_higher_return", rises,
             f"mean achieved over {len(SEEDS)} seeds: low {mean['low']:.0f} < medium {mean['medium']:.0f} < "
             f"high {mean['high']:.0f}, and high > low in every seed ({per_seed[2].round(0)} vs "
             f"{per_seed[0].round(0)})")
# The ceiling: no significant gain beyond the best. Two standard errors of the difference, pooled over all
# seeds' episodes (CartPole returns vary by ~100 between episodes).
hi = np.array(episode_returns["high"]).ravel()
beyond = np.array(episode_returns["beyond (2x best)"]).ravel()
gain = float(beyond.mean() - hi.mean())
se = float(np.sqrt(hi.var(ddof=1) / len(hi) + beyond.var(ddof=1) / len(beyond)))
report.add("gain_beyond_best", gain)
report.add("gain_beyond_best_2se", 2 * se)
report.claim("ceiling_at_data_best", gain <= 2 * se and beyond.mean() <= max(best.values()),
             f"asking for 1000 instead of 500 changes the achieved return by {gain:+.0f} (2 standard errors: "
             f"{2 * se:.0f}); achieved {beyond.mean():.0f} <= data best {max(best.values()):.0f}")

fig, ax = plotting.new_figure()
xs = list(TARGETS.values())
plotting.sweep(ax, xs, np.array([achieved[k] for k in TARGETS]).T, xlabel="requested return (target)",
               ylabel="achieved return", title="Requested vs achieved return",
               label=f"Decision Transformer (n={len(SEEDS)} seeds)")
ax.plot([0, max(xs)], [0, max(xs)], ls=":", color="gray", label="achieved = requested")
ax.axhline(max(best.values()), ls="--", color="C3", lw=1, label="best return in the data")
ax.legend(fontsize=8)
report.figure(plotting.save(fig, args.out / "return_dial.png"))

# %% [markdown]
# ## What this shows, and what it does not
#
# The Decision Transformer turns "which behaviour in the data should I imitate?" into an input. It never
# estimates a value and never queries an action the data does not support, so it has no over-estimation
# to fight; the price is that it cannot improve on the data's best trajectory the way a Q-learner can
# (by stitching good pieces of different trajectories). Exercise 3 sweeps the dial more finely.

# %%
report.save()
