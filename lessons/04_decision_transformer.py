# %% [markdown]
# # Lesson 4 — The Decision Transformer: RL as sequence modelling
#
# Lessons 1-3 learned a value function and fought its over-estimation off the data. The Decision
# Transformer (Chen et al., 2021) drops the value function altogether. It writes each trajectory as a
# sequence of tokens, three per step,
#
# $$\hat R_1, s_1, a_1, \hat R_2, s_2, a_2, \ldots \qquad \text{with the return-to-go} \quad
# \hat R_t = \sum_{t'=t}^{T} r_{t'} = r_t + r_{t+1} + \dots + r_T,$$
#
# and trains a GPT-style model with **causal** self-attention to predict $a_t$ from everything up to $s_t$,
# by plain supervised learning (cross-entropy for CartPole's two actions):
#
# $$L = \mathbb{E}_{\text{window}}\Big[\frac{1}{K}\sum_{t}
# -\log \pi\big(a_t \mid \hat R_{\le t}, s_{\le t}, a_{<t}\big)\Big].$$
#
# Because the return-to-go is an *input*, we can ask for a return when acting: start with
# $\hat R_1 = \text{target}$ and after each reward set $\hat R_{t+1} = \hat R_t - r_t$. On data of mixed
# quality the same model then plays a
# poor, a medium or a good game depending on what it is asked for. What it should not do is play better
# than anything it has seen: it imitates trajectories, and no trajectory in the data earns more than the
# best. This lesson measures both, on data whose best episode is well below CartPole's 500, so that
# "no better than the data's best" is something the model could fail.
#
# ## What the newsletter's sketch got wrong, and the test that fails when the bug is put back
#
# All in `tests/test_decision_transformer.py`; the code below is the package's, which has none of them.
#
# 1. **It passed the token sequence to `nn.TransformerDecoder` as both target and memory.** The target
#    side is causally masked, but cross-attention reads the memory unmasked: the prediction at s_t sees
#    a_t and every later token, training becomes a copy task, and acting has nothing to copy. Here: causal
#    self-attention only. Test: `test_prediction_at_t_ignores_later_tokens` (and
#    `test_the_sketchs_decoder_memory_leaks_the_future`: the same check catches the sketch's construction).
# 2. **It compared `pred[:, :-1]` with `actions[:, 1:]`.** The output at the state token of step t is the
#    guess of a_t, the action taken in s_t, not of a_{t+1}. Here: `action_loss`. Tests:
#    `test_loss_compares_prediction_at_s_t_with_a_t`, `test_tiny_model_overfits_a_tiny_dataset`.
# 3. **It summed returns-to-go within the window.** Every window would then end with "nothing left to
#    earn"; R_t runs to the end of the *episode*. Here: `OfflineDataset.returns_to_go`, cut into windows by
#    `TrajectorySampler.window`. Test: `test_window_returns_to_go_are_suffix_sums_to_episode_end`.
# 4. **It kept the target return constant while acting.** The model is told "all of it is still to come"
#    at every step, a situation no training window shows after its first step. Here: `next_return_to_go`
#    in `DTPolicy.observe`. Tests: `test_target_decreases_by_the_rewards`,
#    `test_target_decreases_in_evaluate`, `test_policy_uses_its_rtg_update`.
# 5. **It crashed with zero batches when the batch size exceeded the episode count.** It batched whole
#    episodes (`n_episodes // batch_size` batches); here windows are drawn per step. Test:
#    `test_batch_larger_than_the_episode_count`.
# 6. **It trained the discrete actions with a mean-squared error**, as if CartPole's actions 0 and 1 were
#    numbers on a line. A categorical head outputs logits, and its loss is the negative log-likelihood of the
#    data's action, $-\log \mathrm{softmax}(z_t)[a_t]$ (the cross-entropy); an MSE to the one-hot of $a_t$
#    gives another value and even punishes a confident, right prediction (a logit above 1). Here: `action_loss`
#    (cross-entropy for discrete actions, MSE only for continuous ones). Test:
#    `test_discrete_action_loss_is_the_cross_entropy_at_the_data_action_not_an_mse`.
#
# Exercise 3 has you write items 1 (as the causal mask) to 4 yourself, with a check for each.

# %%
from __future__ import annotations

import numpy as np
import torch

from offline_rl import plotting
from offline_rl.algos import decision_transformer as dt
from offline_rl.course import LessonReport, cartpole, lesson_args, show_source
from offline_rl.data import DatasetSpec
from offline_rl.evaluation import evaluate
from offline_rl.training import train

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(4, quick=QUICK)
report = LessonReport(args)
QUICK = args.quick
SEEDS = [args.seed + i for i in range(3)]
EPISODES_PER_FRACTION = 5 if QUICK else 10  # per random fraction; 4 fractions
RANDOM_FRACTIONS = (1.0, 0.9, 0.7, 0.5)  # no heuristic-only episodes: the data's best stays well below 500
STEPS = 120 if QUICK else 1000
# "small": embedding 64, 2 layers, 4 heads, context 20 (CartPole needs no more); "tiny" for --quick.
PRESET = "tiny" if QUICK else "small"
EVAL_EPISODES = 4 if QUICK else 20
# Requested returns as multiples of each seed's best episode return in the data.
TARGETS = {"low": 0.2, "medium": 0.5, "high (the data's best)": 1.0, "beyond (2x best)": 2.0}
print(f"device {args.device}; {'quick' if QUICK else 'full'} run: {STEPS} steps, preset {PRESET}, seeds {SEEDS}")

# %% [markdown]
# ## The code this lesson runs
# The causal mask (`causal_mask`: token i may use tokens j <= i), the model (`DecisionTransformer.forward`:
# embeddings, interleaved tokens, the mask with padding, the action read at the state tokens), the loss, the
# windows and the target's update while acting.

# %%
show_source(dt.causal_mask, dt.DecisionTransformer.forward, dt.action_loss, dt.TrajectorySampler.window,
            dt.next_return_to_go)

# %% [markdown]
# ## Data of mixed quality, with a best episode well below 500
#
# The CartPole behaviour policy of `offline_rl.collect` at four random fractions, from 1.0 (uniformly
# random, return ~20) to 0.5 (half the heuristic, up to ~270), concatenated. Without the
# heuristic-only episodes (return 500, CartPole's cap), the data's best is a ceiling a model could
# pass.

# %%
datasets = {seed: cartpole.mixed_quality_dataset(EPISODES_PER_FRACTION, RANDOM_FRACTIONS, seed=seed,
                                                 device=args.torch_device) for seed in SEEDS}
best = {seed: float(d.episode_returns().max()) for seed, d in datasets.items()}
for seed, d in datasets.items():
    r = d.episode_returns().cpu().numpy()
    print(f"seed {seed}: {d.n_episodes} episodes, {len(d)} steps, return min {r.min():.0f} "
          f"median {np.median(r):.0f} max {r.max():.0f}")

# %% tags=["harness"]
report.claim("data_is_mixed", all(float(d.episode_returns().min()) < 50 and 150 < best[s] < 450
                                  for s, d in datasets.items()),
             "every seed's data holds episodes below 50 and its best lies between 150 and 450 (below CartPole's "
             f"500): best per seed {best}")
report.add("random_fractions", list(RANDOM_FRACTIONS))
report.add("data_return_min", float(min(d.episode_returns().min() for d in datasets.values())))
report.add("data_return_max", best)
report.add("data_episodes", datasets[SEEDS[0]].n_episodes)

# %%
fig, ax = plotting.new_figure()
for i, (seed, d) in enumerate(datasets.items()):
    ax.hist(d.episode_returns().cpu().numpy(), bins=np.linspace(0, 500, 26), histtype="step", lw=1.5,
            color=f"C{i}", label=f"seed {seed}")
ax.set_xlabel("episode return")
ax.set_ylabel("episodes")
ax.set_title("Mixed CartPole data (one line per seed's data)")
ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
report.figure(plotting.save(fig, args.out / "data_returns.png"),
              "the spread of the data's episode returns, and where each seed's best episode lies: a return the DT is "
              "asked for beyond that has never been seen")

# %% [markdown]
# ## Training: supervised learning on windows
#
# One seed = one dataset, one model, one sampler. `train` is the toolbox's shared loop; the agent's
# `train_step` is one AdamW step (weight decay 1e-4, linear warm-up, gradient norm clipped at 0.25) on the
# masked cross-entropy above. The loss falls below log 2 = 0.69 (a coin flip). How far below an honest
# model can go on this data is the next section's question.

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

# %% tags=["harness"]
report.claim("loss_falls", all(logs[s]["metrics"]["loss_action"][-1] < logs[s]["metrics"]["loss_action"][0] - 0.05
                               for s in SEEDS),
             "the action loss falls by more than 0.05 nats in every seed (loss_first -> loss_last)")
report.add("config", {k: v for k, v in vars(agents[SEEDS[0]].config).items()})
report.add("train_steps", STEPS)
report.add("loss_first", [logs[s]["metrics"]["loss_action"][0] for s in SEEDS])
report.add("loss_last", [logs[s]["metrics"]["loss_action"][-1] for s in SEEDS])

# %% [markdown]
# ## Learning the behaviour, or remembering the episodes?
#
# Every step of this data is a random action with probability $f \ge 0.5$ (the episode's random fraction),
# and a random action is the heuristic's with probability 1/2. So even a predictor that knows the state and
# $f$ gives the logged action probability $1 - f/2$ at best, and pays the binary entropy $H(f/2)$ per step:
# averaged over the steps, about 0.6 nats (`cartpole.mixed_quality_loss_floor`). The returns-to-go can tell a
# little more (a low one says that the episode ends soon, after bad actions), but on episodes it has not seen,
# a model that learned the behaviour should score near that floor. We measure the training objective,
# with dropout off, on every window of the training data and of *fresh* episodes: the same behaviour and
# fractions, collected with other seeds, never trained on (`dt.dataset_loss`).
#
# > **What an earlier version of this lesson got wrong: it read the low loss as the random part being
# > unpredictable.** A training loss of 0.15 nats is far *below* what any model can reach on new episodes of
# > this behaviour; it is the model remembering the actions of its 40 episodes, random ones included.

# %%
fresh = {seed: cartpole.mixed_quality_dataset(EPISODES_PER_FRACTION, RANDOM_FRACTIONS, seed=seed + 100,
                                              device=args.torch_device) for seed in SEEDS}
floor = {seed: cartpole.mixed_quality_loss_floor(fresh[seed], EPISODES_PER_FRACTION, RANDOM_FRACTIONS)
         for seed in SEEDS}
loss_train = {seed: dt.dataset_loss(agents[seed], datasets[seed]) for seed in SEEDS}
loss_fresh = {seed: dt.dataset_loss(agents[seed], fresh[seed]) for seed in SEEDS}
for seed in SEEDS:
    print(f"seed {seed}: loss on its training data {loss_train[seed]:.3f}, on fresh episodes {loss_fresh[seed]:.3f}; "
          f"the floor for fresh episodes {floor[seed]:.3f} (log 2 = {np.log(2):.3f})")

# %% tags=["harness"]
report.claim("train_loss_below_noise_floor", all(loss_train[s] < floor[s] for s in SEEDS),
             "in every seed the loss on the training data (dropout off) is below the floor an honest state-only "
             f"predictor has on fresh episodes: {loss_train} vs {floor}")
report.claim("fresh_loss_above_train_loss", all(loss_fresh[s] > loss_train[s] + 0.1 for s in SEEDS),
             f"in every seed the loss on fresh episodes exceeds the training data's by more than 0.1 nats: "
             f"{loss_fresh} vs {loss_train}")
report.add("loss_train_data", loss_train)
report.add("loss_fresh_episodes", loss_fresh)
report.add("loss_floor_fresh_episodes", floor)

# %%
report.figure(cartpole.plot_dt_losses(logs, floor, loss_fresh, args.out / "training_loss.png"),
              "each seed's training loss falling below the grey log 2 line and then below the dotted floor, which no "
              "model reaches on new episodes, while the crosses (the same loss on fresh episodes) sit far above it")

# %% [markdown]
# ## Turning the dial
#
# Each trained model is evaluated at 0.2, 0.5, 1 and 2 times the best return in its data. The policy
# decrements its target by every reward, so "R_t" always says how much is still to come. All targets of
# a seed are compared on the same evaluation episodes (the same seed).
#
# What to look at: the achieved return should climb with the requested one, tracking the diagonal at
# first, and stay below the data's best however much more is asked for.

# %%
achieved = {name: [] for name in TARGETS}  # per target: one mean per seed
episode_returns = {name: [] for name in TARGETS}
for seed in SEEDS:
    env_fn = DatasetSpec.from_dataset(datasets[seed]).make_env
    for name, f in TARGETS.items():
        r = evaluate(agents[seed].policy(target_return=f * best[seed]), env_fn, episodes=EVAL_EPISODES,
                     num_envs=EVAL_EPISODES, seed=50_000 + seed).returns
        achieved[name].append(float(r.mean()))
        episode_returns[name].append(r.tolist())
    print(f"seed {seed}: " + ", ".join(f"{name} {TARGETS[name] * best[seed]:.0f} -> {achieved[name][-1]:.0f}"
                                       for name in TARGETS))

# %% tags=["harness"]
report.add("target_multiples_of_best", TARGETS)
report.add("targets_per_seed", {name: [f * best[s] for s in SEEDS] for name, f in TARGETS.items()})
report.add("achieved_return_mean_per_seed", achieved)
report.add("achieved_episode_returns", episode_returns)
report.add("eval_episodes", EVAL_EPISODES)

names = list(TARGETS)
mean = {k: float(np.mean(v)) for k, v in achieved.items()}
per_seed = np.array([achieved[k] for k in names[:3]])  # (3 targets up to the best, seeds)
rises = bool(mean[names[0]] < mean[names[1]] < mean[names[2]] and (per_seed[2] > per_seed[0]).all())
report.claim("higher_target_higher_return", rises,
             f"mean achieved over {len(SEEDS)} seeds: low {mean[names[0]]:.0f} < medium {mean[names[1]]:.0f} < "
             f"at the best {mean[names[2]]:.0f}, and at the best > low in every seed ({per_seed[2].round(0)} vs "
             f"{per_seed[0].round(0)})")
# The ceiling, stated so that it can fail: the data's best is below CartPole's 500, so a model that did
# better than its data could show it.
top = np.array(achieved[names[-1]])
bests = np.array([best[s] for s in SEEDS])
report.add("achieved_at_2x_best_minus_data_best", (top - bests).tolist())
report.claim("ceiling_below_data_best", bool((top < bests).all()),
             f"asking for 2x the data's best, the mean achieved return stays below that seed's data best in "
             f"{int((top < bests).sum())} of {len(SEEDS)} seeds (achieved {top.round(0)} vs best {bests.round(0)})")
# And asking beyond the best buys nothing: two standard errors of the difference, pooled over all seeds'
# episodes (CartPole returns vary by ~100 between episodes).
hi = np.array(episode_returns[names[-2]]).ravel()
beyond = np.array(episode_returns[names[-1]]).ravel()
gain = float(beyond.mean() - hi.mean())
se = float(np.sqrt(hi.var(ddof=1) / len(hi) + beyond.var(ddof=1) / len(beyond)))
report.claim("no_gain_beyond_best", gain <= 2 * se,
             f"asking for 2x the best instead of the best changes the achieved return by {gain:+.0f} (pooled over "
             f"{len(hi)} episodes; 2 standard errors: {2 * se:.0f})")

report.add("gain_beyond_best", gain)
report.add("gain_beyond_best_2se", 2 * se)

# %%
fig, ax = plotting.new_figure(width=7.5)
xs = np.array(list(TARGETS.values()))
ys = np.array([achieved[k] for k in TARGETS]).T / bests[:, None]  # (seeds, targets), in units of the data's best
for i, s in enumerate(SEEDS):
    ax.plot(xs, ys[i], "o", color=f"C{i}", alpha=0.8, ms=5,
            label=f"seed {s} (mean of {EVAL_EPISODES} episodes; data's best {best[s]:.0f})")
ax.plot(xs, ys.mean(0), "-", color="k", lw=1.5, label=f"mean over {len(SEEDS)} seeds")
ax.plot([0, xs.max()], [0, xs.max()], ls=":", color="gray", label="achieved = requested")
ax.axhline(1.0, ls="--", color="C3", lw=1.2, label="the data's best return")
ax.set_xlabel("requested return / the data's best return")
ax.set_ylabel("achieved return / the data's best return")
ax.set_ylim(0, max(2.1, float(ys.max()) * 1.05))
ax.set_title("Requested vs achieved return (each seed's own data)")
ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
ax.grid(alpha=0.3)
report.figure(plotting.save(fig, args.out / "return_dial.png"),
              "whether the black mean line follows the dotted achieved = requested diagonal up to the red line "
              "(the data's best return) and flattens past it: the dial works inside the data, not beyond")

# %% [markdown]
# ## What this shows, and what it does not
#
# The Decision Transformer turns "which behaviour in the data should I imitate?" into an input. It never
# estimates a value and never queries an action the data does not support, so it has no over-estimation
# to fight; the price is that it has no mechanism to improve on the data's best trajectory the way a
# Q-learner can (by stitching good pieces of different trajectories): the claims above say whether this
# run stayed under that ceiling. Lesson 6 puts it beside BC and the value-based methods on the same data;
# exercise 3 has you write its four delicate parts.

# %% tags=["harness"]
report.save()
