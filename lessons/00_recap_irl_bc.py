# %% [markdown]
# # Lesson 0 - Recap: inverse RL and behavioral cloning
#
# The previous episode ended with three exercises. This lesson solves them, with the from-scratch
# `LinearIRL`, `MaxEntIRL` and `BehavioralCloning` of this package, and measures every statement it
# makes (`summary.json` in the output folder holds each claim with the numbers behind it).
#
# 1. **Tiny IRL** on the 5x5 grid: recover a reward from expert trajectories (projection method).
# 2. **The compounding-error cliff**: a behavioral clone of a CartPole expert, from normal and from
#    jolted start states.
# 3. **MaxEnt IRL and its blind spot**: what a reward learned from visitation knows about cells the
#    data never shows.
#
# Run it with `offline-rl lesson 0` (or `--quick`, well under a minute). Each experiment also exists as
# a stand-alone script in `solutions/recap_*.py`; all of them call `offline_rl.course.recap`.

# %%
from offline_rl.course import LessonReport, lesson_args, recap

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(0, quick=QUICK)
report = LessonReport(args)
seeds = tuple(args.seed + i for i in range(3 if args.quick else 5))  # --seed shifts every seed
print(f"lesson 0 ({'quick' if args.quick else 'full'}), seeds {seeds}, writing to {args.out}")

# %% [markdown]
# ## 1. Tiny IRL: apprenticeship learning by projection (Abbeel & Ng, 2004)
#
# The grid's true reward is +1 for landing in cell (4, 4); with gamma = 0.9 value iteration gives the
# expert, and we record its trajectories of 12 steps from the starts 0, 2, 10 and 20. Then we throw the
# reward away. The reward model is linear, R(s, a) = w . phi(s, a), with phi the one-hot of the cell you
# land in, so w *is* a reward per cell. The expert is summarised by its discounted feature expectations
# mu_E = (1/m) sum_j sum_t gamma^t phi(s_t, a_t), and each iteration
#
# - solves the MDP for the current w (value iteration) and measures that policy's mu_i,
# - projects mu_E onto the line from the previous projection mu_bar towards mu_i,
#   mu_bar <- mu_bar + [(mu_i - mu_bar) . (mu_E - mu_bar) / ||mu_i - mu_bar||^2] (mu_i - mu_bar),
# - sets w = mu_E - mu_bar (the margin t = ||w|| shrinks as the policies approach the expert).
#
# We keep the w whose optimal policy came closest to mu_E (within the budget of 30 iterations the loop
# stops early once a policy matches the expert's feature expectations exactly: then w = 0).
#
# **How "the same policy as the expert" is judged.** The grid is full of ties: from (0, 0), "down" and
# "right" are both optimal. So we ask that, in every non-goal state, the greedy action of the
# *recovered* reward is one of the actions optimal under the *true* reward (Q within a relative 1e-6 of
# the maximum). The seed chooses the random reward whose optimal policy starts the loop.
#
# **What to look at.** The recovered reward is not the true one: it is large at the goal, positive
# along the expert's path and *negative* on cells the first, random policy visited and the expert did
# not. Many rewards explain the same behaviour (reward ambiguity); IRL can only promise one of them.

# %%
irl = recap.tiny_irl(seeds=seeds)
for name, (holds, detail) in irl["claims"].items():
    report.claim(name, holds, detail)
report.add("tiny_irl", {"seeds": irl["seeds"],
                        "iterations_run": [r["iterations_run"] for r in irl["runs"]],
                        "best_iteration": [r["best_iteration"] for r in irl["runs"]],
                        "states_matching": [r["states_matching"] for r in irl["runs"]],
                        "recovered_reward_seed0": irl["runs"][0]["w"].tolist(),
                        "pearson_true": [r["pearson_true"] for r in irl["runs"]],
                        "spearman_closeness": [r["spearman_closeness"] for r in irl["runs"]]})
report.figure(recap.plot_tiny_irl(irl, args.out / "tiny_irl.png"))

# %% [markdown]
# ## 2. The compounding-error cliff of behavioral cloning
#
# Behavioral cloning is supervised learning on the expert's (s, a) pairs,
# min_theta E_(s,a)~D [-log pi_theta(a | s)]. It is only trained on the states the expert visits. Ross &
# Bagnell's argument: a small per-step error eps takes the clone off that distribution, where its errors
# grow, so the cost can grow like eps * T^2 over a horizon T.
#
# First a CartPole-v1 expert: REINFORCE with a learned baseline (`offline_rl.algos.reinforce`), trained
# until its greedy policy averages >= 495 on check episodes, then measured on 20 fresh episodes
# (it is cached under `results/cache/`; delete that folder to retrain). We clone it from 50 of its
# episodes (an MLP classifier, cross-entropy, the shared training loop), and evaluate the clone over
# the episodes from normal starts and from starts *jolted* by U(-0.15, 0.15) on every state component
# (cart position and velocity, pole angle and angular velocity), 500 steps at most. The expert is
# evaluated from the very same jolted starts, which separates the clone's compounding error from the
# physics (a pole jolted 0.2 rad with the wrong angular velocity may be lost whoever balances it).
#
# **What to look at.** The right panel sweeps the jolt size from 0 to 0.3: where does the clone's
# episode length fall off, and does the expert fall with it?

# %%
cliff = recap.bc_cliff(seeds=seeds, eval_episodes=20 if args.quick else 50,
                       sweep=(0.0, 0.15, 0.3) if args.quick else (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3),
                       verbose=True, device=args.torch_device)
for name, (holds, detail) in cliff["claims"].items():
    report.claim(name, holds, detail)
report.add("bc_cliff", {k: cliff[k] for k in ("seeds", "jolt", "sweep", "data_episodes", "eval_episodes", "bc_steps",
                                              "clone_normal_mean", "clone_jolted_mean", "expert_jolted_mean",
                                              "expert_return_mean", "sweep_clone_mean", "sweep_expert_mean",
                                              "data_pole_angle_std", "bc_train_accuracy", "per_seed")})
print(f"the clone reproduces {[round(a, 3) for a in cliff['bc_train_accuracy']]} of the expert's actions on its "
      f"data; the pole angle in the data has std {cliff['data_pole_angle_std']:.3f} rad, the jolt reaches "
      f"+-{cliff['jolt']} rad")
report.figure(recap.plot_bc_cliff(cliff, args.out / "bc_cliff.png"))

# %% [markdown]
# **Reading the result honestly.** Look at the claim `clone_jolted_clearly_shorter` above: we demand
# that jolted starts last at most 80% of the normal length, in every seed. When we ran it, it did not
# hold: the clone lasts almost as long from jolted starts, although the jolt moves the pole angle far
# beyond the spread of angles in the expert's data (compare the two numbers printed above). CartPole
# forgives, and a ReLU network extrapolates the expert's nearly linear rule well beyond the states it
# was trained on. The cliff is real but it lies at larger jolts (`clone_cliff_at_largest_jolt`), and
# the expert falls off it too: there the physics, not the cloning, loses the pole. Compounding error
# bites harder in tasks where one mistake is not undone by the next action.

# %% [markdown]
# ## 3. MaxEnt IRL and its blind spot (Ziebart et al., 2008)
#
# Maximum-entropy IRL models the expert as pi(tau) ~ exp(sum_t r_theta(s_t)). The log-likelihood's
# gradient is a difference of state visitations,
#
#     grad_theta L = sum_s (D_expert(s) - D_theta(s)) grad_theta r_theta(s),
#
# where D_theta is the expected visitation of the soft-optimal policy of the current reward (soft value
# iteration, V(s) = log sum_a exp Q(s, a), then 12 steps of forward propagation from every start).
# `MaxEntIRL.update(expert_states, policy_states)` takes one Adam step on it; `reward_net` maps a
# state's feature vector (here the one-hot of the cell) to a scalar (an MLP 25 -> 64 -> 64 -> 1).
# The expert picks uniformly among the optimal actions, starting from every non-goal cell.
#
# We run 40 rounds and print the correlation with the true reward every 8 rounds. Then we train it
# again with data that only records the **top two rows** (cells 0-9): both visitations are zero below.
#
# **What to look at.** The right heatmap: below the red line the data says nothing. Rewards are only
# defined up to a constant, so we compare seeds after shifting each by its mean over the observed
# cells, and ask whether different seeds agree on the *pattern* of the reward. The cell-by-cell spread
# is reported too (it does not separate the regions clearly: the data does push the unseen region's
# overall level up, because the expert leaves the top rows as fast as it can; only the pattern is free).

# %%
maxent = recap.maxent_blind_spot(seeds=seeds, rounds=40, report_every=8, verbose=True)
for name, (holds, detail) in maxent["claims"].items():
    report.claim(name, holds, detail)
report.add("maxent", {k: maxent[k] for k in ("seeds", "rounds", "corr_rounds", "correlations", "correlation_monotone",
                                             "spread_seen", "spread_blind", "spread_ratio", "seed_agreement_seen",
                                             "seed_agreement_blind", "blind_offset_mean", "corr_blind_cells_top_only",
                                             "corr_blind_cells_full")})
report.figure(recap.plot_maxent(maxent, args.out / "maxent_blind_spot.png"))

# %% [markdown]
# ## Take-aways
#
# - IRL recovers *a* reward that explains the behaviour, not *the* reward: the greedy policies agree,
#   the rewards do not.
# - Behavioral cloning copies actions on the expert's states; what it does elsewhere is extrapolation,
#   and whether that extrapolation fails gracefully depends on the task - measure it, do not assume it.
# - A reward learned from data is only constrained where the data goes. Offline RL has the same blind
#   spot in its Q-function, which is what the next lessons are about.

# %%
report.save()
