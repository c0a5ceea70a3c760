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
#    numbers on a line. For the sketch's own continuous actions an MSE is right (the Gaussian likelihood with
#    a fixed variance); it is wrong only once the actions are categorical, as here. A categorical head outputs
#    logits, and its loss is the negative log-likelihood of the data's action,
#    $-\log \mathrm{softmax}(z_t)[a_t]$ (the cross-entropy); an MSE to the one-hot of $a_t$ gives another value
#    and even punishes a confident, right prediction (a logit above 1). Here: `action_loss` (cross-entropy for
#    discrete actions, MSE only for continuous ones). Test:
#    `test_discrete_action_loss_is_the_cross_entropy_at_the_data_action_not_an_mse`.
#
# Exercise 3 has you write items 1 (as the causal mask) to 4 yourself, with a check for each.

# %%
from __future__ import annotations

import numpy as np

from offline_rl import plotting, runs
from offline_rl.algos import decision_transformer as dt
from offline_rl.course import LessonReport, cartpole, claims, lesson_args, show_source
from offline_rl.data import DatasetSpec
from offline_rl.training import KeepLowestHeldout, train

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(4, quick=QUICK)
report = LessonReport(args)
QUICK = args.quick
SEEDS = [args.seed + i for i in range(3)]
EPISODES_PER_FRACTION = 5 if QUICK else 40  # per random fraction; 4 fractions
# No heuristic-only episodes, and none above 40% heuristic: with 40 episodes a fraction, 0.5's best episodes
# already reach CartPole's cap of 500 (a ceiling that cannot fail); at 0.6 every seed's best is 170-410.
RANDOM_FRACTIONS = (1.0, 0.9, 0.7, 0.6)
HOLDOUT = 0.2  # the share of each seed's episodes held out of training: their loss picks the model kept
STEPS = 120 if QUICK else 1000
LOG_EVERY = max(STEPS // 40, 5)  # the held-out loss is measured at every log window
# "small": embedding 64, 2 layers, 4 heads, context 20 (CartPole needs no more); "tiny" for --quick. The
# learning rate is the paper's 1e-4, not the preset's 6e-4: at 6e-4 the held-out loss is lowest within the
# first 100 steps (the warm-up) and rises from there, so "the best model" would be one that barely trained.
PRESET, LR = ("tiny", 1e-3) if QUICK else ("small", 1e-4)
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
# random, return ~20) to 0.6 (40% the heuristic, up to a few hundred), 40 episodes each, concatenated.
# Without the heuristic-only episodes (return 500, CartPole's cap), the data's best is a ceiling a model
# could pass.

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
# ## Training: supervised learning on windows, and a held-out part of the data
#
# One seed = one dataset, one model, one sampler, built by `runs.build` as `offline-rl train dt` builds them
# (seeded, then the model, then its window sampler). `train` is the toolbox's shared loop; the agent's
# `train_step` is one AdamW step (weight decay 1e-4, linear warm-up, gradient norm clipped at 0.25) on the
# masked cross-entropy above. A fifth of each seed's episodes is held out (`OfflineDataset.split_episodes`:
# whole episodes, drawn with the seed) and never trained on; at every log window the loop measures the same
# loss on them with dropout off (`window_metrics=KeepLowestHeldout(...)`, what `offline-rl train dt --holdout
# 0.2` does) and keeps a copy of the weights where it was lowest. That step is the model's budget: the point
# after which more training only fits the training episodes better.

# %%
show_source(KeepLowestHeldout)
agents, kept, logs, budget, heldout, best = {}, {}, {}, {}, {}, {}
for seed in SEEDS:
    train_part, heldout[seed] = datasets[seed].split_episodes(HOLDOUT, seed=seed)
    spec = DatasetSpec.from_dataset(train_part)
    best[seed] = float(train_part.episode_returns().max())  # the best episode the model trained on
    agent, sampler = runs.build("dt", train_part, seed, PRESET, {"lr": LR}, device=args.torch_device)
    keeper = KeepLowestHeldout(heldout[seed])
    res = train(agent, sampler, STEPS, seed=seed, log_every=LOG_EVERY, progress=False, window_metrics=keeper)
    kept[seed] = dt.make_agent(spec, args.torch_device, preset=PRESET, dataset=train_part, lr=LR)
    keeper.restore(kept[seed])  # the weights at the lowest held-out loss
    agents[seed], logs[seed], budget[seed] = agent, res["log"], keeper.best_step
    datasets[seed] = train_part
    m = res["log"]["metrics"]
    print(f"seed {seed}: {train_part.n_episodes} episodes trained on, {heldout[seed].n_episodes} held out; loss "
          f"{m['loss_action'][0]:.3f} -> {m['loss_action'][-1]:.3f}; held-out loss lowest {keeper.best_value:.3f} "
          f"at step {keeper.best_step}, {m['heldout_loss_action'][-1]:.3f} at the end; "
          f"{res['train_steps_per_s']:.1f} train steps/s")

# %% tags=["harness"]
report.claim("loss_falls", all(logs[s]["metrics"]["loss_action"][-1] < logs[s]["metrics"]["loss_action"][0] - 0.05
                               for s in SEEDS),
             "the action loss on the training batches falls by more than 0.05 nats in every seed (loss_first -> "
             "loss_last)")
report.add("config", {k: v for k, v in vars(agents[SEEDS[0]].config).items()})
report.add("train_steps", STEPS)
report.add("heldout_fraction", HOLDOUT)
report.add("budget_steps_lowest_heldout_loss", budget)
report.add("loss_first", [logs[s]["metrics"]["loss_action"][0] for s in SEEDS])
report.add("loss_last", [logs[s]["metrics"]["loss_action"][-1] for s in SEEDS])
report.add("heldout_curves", {s: {"steps": logs[s]["steps"], "heldout_loss_action": logs[s]["metrics"][
    "heldout_loss_action"]} for s in SEEDS})

# %% [markdown]
# ## Learning the behaviour, or remembering the episodes?
#
# Every step of this data is a random action with probability $f \ge 0.6$ (the episode's random fraction),
# and a random action is the heuristic's with probability 1/2. So even a predictor that knows the state and
# $f$ gives the logged action probability $1 - f/2$ at best, and pays the binary entropy $H(f/2)$ per step:
# averaged over the steps, about 0.6 nats (`cartpole.mixed_quality_loss_floor`, here on each seed's held-out
# episodes). The returns-to-go can tell a little more (a low one says that the episode ends soon, after bad
# actions), but on episodes it has not seen, a model that learned the behaviour should score near that floor.
# Besides the held-out episodes (which chose the model, so they are not an untouched test), *fresh* episodes
# of the same behaviour, collected with other seeds, measure both models: the kept one and the last one.
#
# > **What an earlier version of this lesson got wrong: it read the low loss as the random part being
# > unpredictable, and it used the last model.** With 10 episodes per fraction and the preset's learning rate
# > the training loss reached 0.10-0.14 nats after 1,000 steps, far *below* what any model can reach on new
# > episodes of this behaviour, and the same model scored 1.7-2.0 nats on fresh ones: it was remembering the
# > actions of its 40 episodes, random ones included. This version has four times the episodes, the paper's
# > learning rate and the model of the lowest held-out loss.

# %%
fresh = {seed: cartpole.mixed_quality_dataset(EPISODES_PER_FRACTION, RANDOM_FRACTIONS, seed=seed + 100,
                                              device=args.torch_device) for seed in SEEDS}
floor = {seed: cartpole.mixed_quality_loss_floor(heldout[seed], EPISODES_PER_FRACTION, RANDOM_FRACTIONS,
                                                 heldout[seed].metadata["holdout"]["heldout_episodes"])
         for seed in SEEDS}
loss = {name: {seed: dt.dataset_loss(models[seed], data[seed]) for seed in SEEDS}
        for name, models, data in (("train_kept", kept, datasets), ("heldout_kept", kept, heldout),
                                   ("fresh_kept", kept, fresh), ("train_last", agents, datasets),
                                   ("fresh_last", agents, fresh))}
for seed in SEEDS:
    print(f"seed {seed}: the model kept (step {budget[seed]}): loss {loss['train_kept'][seed]:.3f} on its training "
          f"data, {loss['heldout_kept'][seed]:.3f} held out (floor {floor[seed]:.3f}), {loss['fresh_kept'][seed]:.3f} "
          f"on fresh episodes; the last model (step {STEPS}): {loss['train_last'][seed]:.3f} and "
          f"{loss['fresh_last'][seed]:.3f}")

# %% tags=["harness"]
report.claim("heldout_loss_above_noise_floor", all(loss["heldout_kept"][s] >= floor[s] for s in SEEDS),
             "in every seed the kept model's loss on its held-out episodes is at or above their floor: "
             f"{loss['heldout_kept']} vs {floor} (gap "
             f"{ {s: round(loss['heldout_kept'][s] - floor[s], 3) for s in SEEDS} })")
report.claim("last_model_worse_on_fresh_episodes", all(loss["fresh_last"][s] > loss["fresh_kept"][s] for s in SEEDS),
             f"in every seed the last model's loss on fresh episodes exceeds the kept model's: {loss['fresh_last']} vs "
             f"{loss['fresh_kept']}")
report.add("losses", loss)
report.add("loss_floor_heldout_episodes", floor)

# %%
report.figure(cartpole.plot_dt_losses(logs, floor, budget, {"kept": loss["fresh_kept"], "last": loss["fresh_last"]},
                                      args.out / "training_loss.png"),
              "each seed's dashed held-out loss reaching its lowest (the triangle: the model kept) and rising again "
              "while the solid training loss keeps falling towards and below the dotted floor; the circles and "
              "crosses are the kept and the last model on fresh episodes")

# %% [markdown]
# ## Turning the dial
#
# Each model is evaluated at 0.2, 0.5, 1 and 2 times the best return in its training data. The policy
# decrements its target by every reward, so "R_t" always says how much is still to come. All targets of a
# seed are compared on the same evaluation episodes (the same seed). The claims are the kept model's; the
# last model, which trained on to step 1,000, is measured beside it.
#
# What to look at: the achieved return should climb with the requested one, tracking the diagonal at
# first, and stay below the data's best however much more is asked for.

# %%
show_source(cartpole.dt_dial)
achieved, episode_returns = cartpole.dt_dial(kept, datasets, best, TARGETS, SEEDS, EVAL_EPISODES)
achieved_last, episode_returns_last = cartpole.dt_dial(agents, datasets, best, TARGETS, SEEDS, EVAL_EPISODES)
for seed_i, seed in enumerate(SEEDS):
    print(f"seed {seed} (requested -> kept model, last model): " + ", ".join(
        f"{TARGETS[n] * best[seed]:.0f} -> {achieved[n][seed_i]:.0f}, {achieved_last[n][seed_i]:.0f}" for n in TARGETS))

# %% tags=["harness"]
report.add("target_multiples_of_best", TARGETS)
report.add("targets_per_seed", {name: [f * best[s] for s in SEEDS] for name, f in TARGETS.items()})
report.add("data_best_trained_on", best)
report.add("achieved_return_mean_per_seed", achieved)
report.add("achieved_episode_returns", episode_returns)
report.add("last_model_achieved_return_mean_per_seed", achieved_last)
report.add("eval_episodes", EVAL_EPISODES)

names = list(TARGETS)
ok, text = cartpole.dial_rises(achieved, names)
report.claim("higher_target_higher_return", ok, "the kept model: " + text)
ok, text = cartpole.dial_rises(achieved_last, names)
report.claim("last_model_higher_target_higher_return", ok, "the last model: " + text)
report.add("last_model_achieved_episode_returns", episode_returns_last)
# The ceiling, stated so that it can fail: the data's best is below CartPole's 500, so a model that did better
# than its data could show it. It is decided on a model whose dial rises: one that ignores the requested return
# stays under the best trivially. Per seed, the return achieved when asking for 2x the best, with two standard
# errors over its episodes, against that seed's best: below it beyond the interval in every seed holds; above it
# beyond the interval in one seed fails; otherwise the interval is too wide (not resolved).
dial_model = "last" if report.claims["last_model_higher_target_higher_return"] else (
    "kept" if report.claims["higher_target_higher_return"] else None)
report.add("ceiling_decided_on", dial_model)
if dial_model is None:
    no_dial = claims.Verdict(claims.NOT_RESOLVED, detectable_gap=float("inf"))
    report.claim("ceiling_below_data_best", no_dial, "neither model's dial rises: a model that ignores the requested "
                 "return stays under the data's best trivially, so the ceiling cannot be tested on it")
    report.claim("no_gain_beyond_best", no_dial, "neither model's dial rises (see ceiling_below_data_best)")
else:
    per_episode = episode_returns_last if dial_model == "last" else episode_returns
    top_eps = np.array(per_episode[names[-1]], dtype=np.float64)  # (seeds, episodes) asked for 2x the best
    bests = np.array([best[s] for s in SEEDS])
    top, top_2se = top_eps.mean(1), 2 * top_eps.std(1, ddof=1) / np.sqrt(top_eps.shape[1])
    report.add("achieved_at_2x_best_minus_data_best", (top - bests).tolist())
    below, above = top + top_2se < bests, top - top_2se > bests
    ceiling = (claims.Verdict(claims.FAILS) if above.any() else claims.Verdict(claims.HOLDS) if below.all()
               else claims.Verdict(claims.NOT_RESOLVED, detectable_gap=float(top_2se.max())))
    report.claim("ceiling_below_data_best", ceiling,
                 f"the {dial_model} model (its dial rises) asked for 2x the data's best: achieved {top.round(0)} "
                 f"+- {top_2se.round(0)} (2 standard errors over {top_eps.shape[1]} episodes) vs that seed's best "
                 f"{bests.round(0)}: below beyond the interval in {int(below.sum())} of {len(SEEDS)} seeds, above "
                 f"in {int(above.sum())}")
    # And asking beyond the best buys nothing: two standard errors of the difference, pooled over all seeds'
    # episodes (CartPole returns vary by ~100 between episodes).
    hi = np.array(per_episode[names[-2]]).ravel()
    beyond = np.array(per_episode[names[-1]]).ravel()
    gain = float(beyond.mean() - hi.mean())
    se = float(np.sqrt(hi.var(ddof=1) / len(hi) + beyond.var(ddof=1) / len(beyond)))
    report.claim("no_gain_beyond_best", gain <= 2 * se,
                 f"the {dial_model} model asked for 2x the best instead of the best: the achieved return changes by "
                 f"{gain:+.0f} (pooled over {len(hi)} episodes; 2 standard errors: {2 * se:.0f})")
    report.add("gain_beyond_best", gain)
    report.add("gain_beyond_best_2se", 2 * se)

# %%
dial_png = cartpole.plot_dt_dial(args.out / "return_dial.png", TARGETS, {"kept": achieved, "last": achieved_last},
                                 best, SEEDS, EVAL_EPISODES)
report.figure(dial_png,
              "whether the solid black line (the model kept) and the dashed one (the last model) follow the dotted "
              "achieved = requested diagonal up to the red line (the data's best return) and flatten past it")

# %% [markdown]
# ## What this shows, and what it does not
#
# The Decision Transformer turns "which behaviour in the data should I imitate?" into an input. It never
# estimates a value and never queries an action the data does not support, so it has no over-estimation
# to fight; the price is that it has no mechanism to improve on the data's best trajectory the way a
# Q-learner can (by stitching good pieces of different trajectories). Whether it stays under that ceiling is
# decided on a model whose dial rises: a model that ignores the requested return stays under the best
# trivially, so the claims test the ceiling on the model that does follow the dial, seed by seed with two
# standard errors over its episodes, and say "not resolved" where that interval straddles the data's best.
#
# Two things the held-out episodes show, in the course's full run (`bench/results/lesson4_full_summary.json`;
# the claims print this run's numbers):
# - **The floor is a state-only floor, and the DT is not state-only.** The return-to-go R_t counts the
#   rewards from step t on, so it carries hindsight about a_t (on CartPole, R_t = 1 says the episode ends
#   right after this action). On held-out episodes the kept model sat within 0.015 nats of the floor, below it
#   in two seeds of three: not remembering, but reading a little of the future out of its input.
# - **The lowest held-out loss is not where the dial is learned.** The action loss is dominated by the
#   random actions (about 0.63 nats a step, whatever the model), and what the return conditioning adds is a
#   few hundredths of a nat; the held-out loss bottomed out after 100-550 steps, where two seeds of three
#   still ignored the requested return (the same return at every target), so `higher_target_higher_return`
#   fails for the kept model. Trained on to step 1,000, the model pays 0.03-0.04 nats on fresh episodes and
#   its training loss falls below the floor (some memorising), and it does turn with the dial; asked for twice
#   the best, it reached about its seed's best (183 against 178 in seed 0 of the record), not clearly under it.
#   Which to call "the" DT is a choice this lesson does not hide: the loss picks the first, the return the
#   second.
#
# Lesson 6 puts it beside BC and the value-based methods on the same data; exercise 3 has you write its four
# delicate parts.

# %% tags=["harness"]
report.save()

# %% [markdown]
# ## Now try exercise 3
# **Exercise 3** (`offline-rl exercise 3`, then `offline-rl check 3`): write the four delicate parts of this
# lesson's Decision Transformer (the returns-to-go of a window, which output is scored against which action, the
# requested return while acting, the causal mask); the package's DT is then trained and run with yours in place
# of its own, and you turn its return dial. Your file, `exercises/ex3_return_dial.py`, holds only the four
# functions.
