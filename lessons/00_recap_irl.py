# %% [markdown]
# # Lesson 0 - Recap I: inverse RL, and what a learned reward does not know
#
# This course follows a newsletter issue, Learn AI #115 ("Offline RL"), and the issue before it, on inverse
# RL and behavioral cloning; "the newsletter" below means them. That previous issue ended with three
# exercises. This lesson and the next (lesson 0b, behavioral cloning) are their solution, written with the
# from-scratch `LinearIRL`, `MaxEntIRL` and `BehavioralCloning` of this package. Every experiment is in the
# lesson's file: which policies, which data, which seeds, and the statistic behind each claim. Each claim is
# written to `summary.json` (in the output folder) with its verdict (holds, fails, or not resolved with the
# smallest gap its test could have detected) and the numbers behind it; a result that holds by construction is
# shown as a demonstration, apart from the claims.
#
# 1. **Tiny IRL** on the 5x5 grid: recover a reward from expert trajectories (projection method).
# 2. **MaxEnt IRL and its blind spot**: what a reward learned from visitation knows about cells the
#    data never shows.
#
# Where the newsletter's own sketch of an exercise got something wrong, a box says what, and names the test
# that shows it. Run the lesson with `offline-rl lesson 0` (`--quick`: seconds), then `offline-rl lesson 0b`.

# %%
import numpy as np

from offline_rl.algos.irl import LinearIRL, LinearIRLConfig, MaxEntIRL, projection_step
from offline_rl.course import LessonReport, claims, lesson_args, recap, recap_claims, show_source
from offline_rl.gridworld import GridWorld

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(0, quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(3 if args.quick else 5)]  # --seed shifts every seed
NEED = claims.seeds_needed(len(SEEDS))  # "in at least NEED of the seeds": 4 of 5 (3 of 3 with --quick)
print(f"lesson 0 ({'quick' if args.quick else 'full'}), seeds {SEEDS}, writing to {args.out}")

# %% [markdown]
# ## 1. Tiny IRL: apprenticeship learning by projection (Abbeel & Ng, 2004)
#
# The grid's true reward is +1 for landing in cell (4, 4); with $\gamma = 0.9$ value iteration gives the
# expert, and we record its trajectories of 12 steps from the starts 0, 2, 10 and 20. Then we throw the
# reward away. The reward model is linear, $R(s, a) = w^\top \phi(s, a)$, with $\phi$ the one-hot of the cell you
# land in, so $w$ *is* a reward per cell. The expert is summarised by its discounted feature expectations
# over its $m$ trajectories,
#
# $$\mu_E = \frac{1}{m}\sum_{j=1}^{m}\sum_t \gamma^t \phi(s^j_t, a^j_t),$$
#
# and each iteration
#
# - solves the MDP for the current $w$ (value iteration) and measures that policy's $\mu_i$,
# - projects $\mu_E$ onto the line from the previous projection $\bar\mu$ towards $\mu_i$ (`projection_step`),
# - sets $w = \mu_E - \bar\mu$ (the margin $t = \lVert w \rVert$ shrinks as the policies approach the expert).
#
# We keep the $w$ whose optimal policy came closest to $\mu_E$. The seed chooses the random reward whose
# optimal policy starts the loop. This is the code that runs:

# %%
show_source(LinearIRL.feature_expectations, projection_step)

# %% [markdown]
# **How "the same policy as the expert" is judged.** The grid is full of ties: from (0, 0), "down" and
# "right" are both optimal. So we ask that, in every non-goal state, the greedy action of the
# *recovered* reward is one of the actions optimal under the *true* reward (Q within a relative 1e-6 of
# the maximum).
#
# > **What the newsletter's sketch got wrong: `np.array_equal` on the policies.** It called the recovered
# > policy the expert's when `np.array_equal` of the two argmax tables held. `argmax` breaks a tie by
# > taking the first of the tied actions, so two policies that are both optimal, and differ only in which
# > tied action they take, are called different. Under a recovered reward the expert's tied actions are
# > rarely tied any more, and which one wins says nothing about the behaviour. Here:
# > `recap.optimal_action_sets` and `recap.states_matching` (the same sets `recap.tie_uniform_expert`
# > spreads its mass over in section 3).
# > Test: `tests/test_irl.py::test_array_equal_of_argmax_policies_breaks_on_ties_and_the_course_check_does_not`
# > (the recovered reward of seed 0 gives an expert policy in all 24 non-goal states, and
# > `np.array_equal` still says no).

# %%
GAMMA, STARTS, LENGTH, IRL_ITERATIONS = 0.9, (0, 2, 10, 20), 12, 30
grid = GridWorld(size=5)
expert_vi = grid.value_iteration(GAMMA)  # the true reward's Q, V and greedy policy
expert_trajs = [grid.rollout(expert_vi.policy, s, LENGTH) for s in STARTS]
eye = np.eye(grid.n_states)


def feature_fn(s: int, a: int) -> np.ndarray:
    return eye[grid.next_state[s, a]]  # phi(s, a) = one-hot of the cell s' you land in


def solver(w: np.ndarray):
    """The RL step inside IRL: value iteration for R(s, a) = w[s'], then the greedy policy's trajectories."""
    pol = grid.value_iteration(GAMMA, reward=w).policy
    return pol, [grid.rollout(pol, s, LENGTH) for s in STARTS]


optimal = recap.optimal_action_sets(expert_vi.q)
irl_runs = []
for seed in SEEDS:
    irl = LinearIRL(LinearIRLConfig(gamma=GAMMA, n_iterations=IRL_ITERATIONS, seed=seed))
    w = irl.learn_reward(expert_trajs, feature_fn, solver)
    irl_runs.append(recap_claims.tiny_irl_run(grid, GAMMA, seed, irl, w, optimal))  # its greedy policy, scores

# %% [markdown]
# Three claims, each a per-seed threshold required in every seed: the recovered reward's greedy policy is an
# expert policy; the reward itself differs from the true one (scaled to max |w| = 1, some cell is more than 0.1
# off, a tenth of the scale); and it rises towards the goal (the goal cell is its unique maximum, and its rank
# correlation with minus the distance to the goal is above 0.34, what 25 cells reach by chance one time in 20:
# $z_{0.95}/\sqrt{n-1}$ with $n = 25$, since Spearman's $\rho$ under no association is about normal with
# variance $1/(n-1)$).

# %% tags=["harness"]
recap_claims.report_tiny_irl(report, irl_runs, SEEDS, n_states=grid.n_states - 1)  # all but the goal

# %%
report.figure(recap_claims.plot_tiny_irl(irl_runs[0], grid, args.out / "tiny_irl.png"),
              "the right map is not the true reward on the left (negative cells where the first, random policy "
              "went), yet its red arrows lead to the goal (4, 4) from every cell, as the expert does")

# %% [markdown]
# **What to look at.** The recovered reward is not the true one: it is large at the goal, positive
# along the expert's path and *negative* on cells the first, random policy visited and the expert did
# not. Many rewards explain the same behaviour (reward ambiguity); IRL can only promise one of them.
#
# > **Where the newsletter's sketch went wrong: `reward_fn(s, 0)` inside the solver.** The RL step of the
# > newsletter's IRL loop, `GridSolver.solve`, turned the current w into a reward per cell with
# > `reward_fn(s, 0) = w . phi(s, 0)`. But phi(s, a) is the cell you *land in*, and action 0 is "up":
# > `reward_fn(s, 0)` is the reward of the cell *above* s. So every inner solve optimised the map shifted
# > down one row (row 0 repeats itself, the bottom row disappears, and with it the goal's reward), and the
# > policies whose feature expectations drive the projection were optimal for a reward the loop never
# > meant. This is a bug in what the loop solves, not a slip of the printout. Here the solver hands w itself
# > to value iteration, whose reward is that of the cell landed in, and the reward of a cell is `w[s]`. The
# > cell below prints both maps. Solved for the shifted map, the recovered reward's greedy policy is an
# > expert policy in only 13 to 16 of the 24 non-goal states (seeds 0-2 of the test), against all 24
# > solved for w. Tests: `tests/test_irl.py::test_reward_fn_with_action_0_reads_the_cell_above` and
# > `tests/test_irl.py::test_a_solver_that_reads_reward_fn_s_0_solves_the_wrong_reward`.

# %%
recap_claims.report_shifted_reward(report, irl_runs[0]["w"], feature_fn, grid.size)  # w vs reward_fn(s, 0)

# %% [markdown]
# ## 2. MaxEnt IRL and its blind spot (Ziebart et al., 2008)
#
# Maximum-entropy IRL models the expert as $\pi(\tau) \propto \exp\big(\sum_t r_\theta(s_t)\big)$. The log-likelihood's
# gradient is a difference of state visitations,
#
# $$\nabla_\theta L = \sum_s \big(D_{\mathrm{expert}}(s) - D_\theta(s)\big)\,\nabla_\theta r_\theta(s),$$
#
# where $D_\theta$ is the expected visitation of the soft-optimal policy of the current reward (soft value
# iteration, $V(s) = \log\sum_a \exp Q(s, a)$, then 12 steps of forward propagation from every start).
# `MaxEntIRL.update` takes one Adam step on it; the reward network maps a cell's one-hot to a scalar (an
# MLP 25 -> 64 -> 64 -> 1). The expert picks uniformly among the optimal actions, from every non-goal cell.
#
# We run 40 rounds from a fresh network per seed. Then we train a *fresh* network per seed again with
# data that only records the **top two rows** (cells 0-9): both visitations are zero below. Note that
# this mask also hides the goal (4, 4), the one cell whose true reward is not 0.
#
# > **What the newsletter's sketch got wrong: a greedy policy's visitation.** Its MaxEnt solution measured
# > $D_\theta$ with the *greedy* policy of the current reward (value iteration, then argmax). The
# > gradient above is the likelihood's only for the soft-optimal policy,
# > $\pi(a \mid s) = \exp\big(Q(s, a) - V(s)\big)$ with the log-sum-exp $V$: that is what makes the
# > expert's visitation the one to match. A greedy policy puts all of its mass on one path, so its
# > visitation jumps whenever the argmax flips, and the model it fits is no longer maximum entropy.
# > Here: `soft_value_iteration`, then `state_visitation`, inside `recap.maxent_train`. Test:
# > `tests/test_irl.py::test_maxent_round_uses_the_soft_optimal_visitation_not_the_greedy_one` (what one
# > round hands to `MaxEntIRL.update` equals the soft-optimal visitation computed independently on a 3x3
# > grid, and the greedy policy's differs).

# %%
show_source(MaxEntIRL.update, recap.maxent_train)

# %%
ROUNDS, REPORT_EVERY, HORIZON, TOP_ROWS = 40, 8, 12, 2
# per seed: a fresh network on the whole grid, a fresh one on the top rows, and the newsletter's sabotage (the
# whole-grid network trained on, on the top rows); `top` is the mask of the observed cells
full_runs, top_runs, continued, top = recap.maxent_runs(grid, SEEDS, ROUNDS, GAMMA, HORIZON, REPORT_EVERY, TOP_ROWS)
corr_rounds, corr = recap_claims.maxent_correlations(full_runs, SEEDS)  # corr: (seeds, reports) Pearson, printed

# %% [markdown]
# **What to look at.** Rewards are only defined up to a constant, so each seed's top-rows reward is
# shifted by its mean over the observed cells. Then: do different seeds agree on the *pattern* of the
# reward (mean pairwise Pearson across seeds), above the line and below it? And does the reward below the
# line still point at the goal (Pearson with the true reward on the never-seen cells)?
#
# > **Two demonstrations, not claims: they hold by construction.** `maxent_blind_spot_loses_goal`: the top-rows
# > mask hides the goal itself, and below the line the true reward is 0 everywhere but there, so the Pearson on
# > the never-seen cells asks whether the network can single out a cell that the data never shows; no
# > reward learned from that data can. The fair version, run at the end of this section, keeps the goal's
# > cell visible and hides the rest of the bottom rows. `maxent_blind_spot_unconstrained` (the seeds agree on
# > the seen cells, not on the never-seen ones): both visitations are 0 on a never-seen cell, so the first
# > layer's weights of its one-hot input get no gradient and keep their random initial values; its reward is
# > each seed's initialisation read through the trained layers, and independent seeds cannot agree there
# > except by chance. Test: `tests/test_recap_verdicts.py::test_a_never_seen_cells_input_weights_keep_their_init`.
# >
# > The claims of this section: the correlation climbs (round 0 to round 8 to round 40, each step higher in
# > every seed; it fails if a step's mean rise + std is under 0.05), and with the whole grid observed the goal
# > holds the largest reward and the bottom rows correlate above 0.5 with the true reward in every seed.

# %% tags=["harness"]
spot = recap_claims.maxent_blind_spot(grid, full_runs, top_runs, continued, observed=top)  # shift, agree, correlate
recap_claims.report_maxent(report, corr_rounds, corr, SEEDS, spot, TOP_ROWS)

# %%
report.figure(recap_claims.plot_maxent(corr_rounds, corr, spot, TOP_ROWS, args.out / "maxent_blind_spot.png"),
              "the left curves climbing towards a correlation of 1; then the right map below the red line, where "
              "the never-seen cells sit nearly uniformly higher than the seen ones and the goal (4, 4) no longer "
              "stands out, as it does in the middle map")

# %% [markdown]
# **What the map shows.** The never-seen cells are not just unconstrained: in the right map they sit
# nearly uniformly *higher* than the seen ones (in the recorded full run, 1.4 to 2.0 against -2.1 to 1.4),
# and the goal's cell does not stand out among them (`blind_offset_mean` in `summary.json`: the mean reward
# below the line, each seed's reward shifted to mean 0 on the seen cells; 1.75 in that run). That is
# optimism in the blind spot, and the data asks for it: the expert's visits leave the top rows quickly on
# their way to the goal, and the only way the soft-optimal policy can leave them as quickly is to find
# more reward below the line. Where below the line, the data cannot say.
#
# > **Where the newsletter's sketch went wrong: the sabotage.** To show the blind spot, the newsletter
# > restricted the expert's *start* states to the top rows. But its expert rollouts last 12 steps and
# > walk from there to the goal (4, 4), so they still cross the bottom rows: the "unvisited" half was
# > visited, and its data had no blind spot to show. Then it went on training the reward network it had
# > *already fitted on the whole grid*, so the never-seen cells would in any case keep what the network
# > learned about them before the cut, and the blind spot looks small. Here the cut is on the data itself
# > (both visitations are multiplied by the mask of the observed cells in `recap.maxent_train`), and a
# > blind spot is about what the data says, so the run starts from a fresh network (as above). The
# > continued run below uses this lesson's cut, so it isolates the second mistake. The numbers: Pearson
# > with the true reward on the never-seen cells, per seed and as means over seeds; the claim
# > `continued_network_hides_blind_spot` holds if the continued network is higher in every seed and fails if
# > the per-seed difference's mean + std is under 0.3.
# > Test: `tests/test_irl.py::test_maxent_sabotage_needs_a_fresh_network`.

# %% tags=["harness"]
recap_claims.report_continued_network(report, spot.corr_blind)

# %% [markdown]
# **The fair blind spot: the goal stays visible.** The same fresh networks, fitted on the top two rows
# *and the goal's cell* (the data now records the visits there). One claim, able to fail:
# `goal_visible_goal_is_best` (the goal holds the unique largest reward in every seed: the data shows it,
# and with the goal hidden no seed could). Beside it, as a demonstration for the reason above,
# `goal_visible_blind_cells_unconstrained` (below the line the seeds still disagree while they agree on the
# seen cells). Its detail also gives, per seed, the Spearman of the never-seen cells' reward with minus the
# distance to the goal: whether the reward there rises towards the goal, which the true reward (0 on all of
# them) does not.

# %%
visible = top.copy()
visible[grid.goal] = True  # the top rows and the goal's cell
fair = recap.maxent_fresh_rewards(grid, SEEDS, ROUNDS, visible, GAMMA, HORIZON)  # (seeds, cells)

# %% tags=["harness"]
recap_claims.report_goal_visible(report, grid, fair, visible, TOP_ROWS)

# %% [markdown]
# ## Take-aways
#
# This quotes the recorded full run (`bench/results/lesson_00_summary.json`, 2026-12-25, 5 seeds), not your run:
# a `--quick` run shows each claim's recorded verdict beside its own. Of its 7 claims, 6 hold and 1 fails; 3
# results are shown as demonstrations, not counted.
#
# - IRL recovers *a* reward that explains the behaviour, not *the* reward: the greedy policies agree (an
#   expert action in all 24 non-goal states, every seed), the rewards do not (Pearson 0.45-0.67 with the true
#   one). `irl_reward_rises_towards_goal` fails: the goal holds the largest recovered reward in 5 of 5 seeds,
#   but the rank correlation with closeness to the goal (0.12-0.46) passes chance's 5% level (0.34) in only 2:
#   away from the goal, the recovered reward follows where the first policy went more than how far the goal is.
# - MaxEnt IRL on the whole grid finds the true reward (Pearson 0.96-0.99 after 40 rounds, the goal largest in
#   every seed); the newsletter's continued network looks as if it had no blind spot (0.98-0.99 on the never-seen
#   cells against -0.34 to 0.43 for a fresh network) only because it remembers the whole grid.
# - A reward learned from data is only constrained where the data goes, and there it may be optimistic.
#   Offline RL has the same blind spot in its Q-function, which is what lessons 1-3 are about.
# - Next, lesson 0b: behavioral cloning, the other way to learn from demonstrations, and where its
#   errors compound.

# %% tags=["harness"]
report.save()
