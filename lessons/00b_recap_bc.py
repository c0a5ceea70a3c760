# %% [markdown]
# # Lesson 0b - Recap II: behavioral cloning, compounding error and DAgger
#
# The second half of the recap of the newsletter's previous issue (lesson 0 was inverse RL). Behavioral
# cloning (BC) learns a policy from demonstrations by supervised learning. Its classic failure is
# *compounding error*: a clone that is right almost everywhere the expert goes still drifts, once it errs,
# into states nobody showed it, where it errs again. This lesson runs two experiments:
#
# 1. **The newsletter's cliff**: clones of a CartPole expert from 1, 5 and 25 demonstrations, and the expert
#    itself, all from the same jolted start states. The verdict, measured: no cliff; CartPole forgives.
# 2. **Where compounding error does exist**, the slippery corridor: a clone whose per-step error on the
#    expert's states is below 1% fails more, per step of horizon, the longer the task. Then the fix, DAgger
#    (ask the expert about the states the *learner* visits), against BC with the same number of expert labels.
#
# Every claim is written to `summary.json` with its verdict (holds, fails, or not resolved with the smallest gap
# its test could have detected) and its numbers; what holds by construction is shown as a demonstration. Run it
# with `offline-rl lesson 0b` (`--quick`: about a minute on 2 cores).

# %%
from offline_rl.algos.bc import BehavioralCloning
from offline_rl.algos.dagger import dagger
from offline_rl.course import LessonReport, claims, compounding, lesson_args, recap, recap_claims, show_source
from offline_rl.gridworld import SlipperyCorridor
from offline_rl.parallel import run_parallel

QUICK = False  # True: a small budget (about a minute), for a first look; `--quick` sets it too
args = lesson_args("0b", quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(3 if args.quick else 5)]  # --seed shifts every seed
NEED = claims.seeds_needed(len(SEEDS))  # "in at least NEED of the seeds": 4 of 5 (3 of 3 with --quick)
print(f"lesson 0b ({'quick' if args.quick else 'full'}), seeds {SEEDS}"
      + (f" (section 1, the cliff, runs the first {len(SEEDS[:2])})" if args.quick else "")
      + f", writing to {args.out}")

# %% [markdown]
# ## 1. The newsletter's cliff: clones of a CartPole expert from jolted starts
#
# Behavioral cloning is supervised learning on the expert's $(s, a)$ pairs,
#
# $$\min_\theta\ \mathbb{E}_{(s,a)\sim D}\big[-\log \pi_\theta(a \mid s)\big].$$
#
# It is trained only on the states the expert visits. (`BehavioralCloning` is the package's, the same one
# lesson 6 uses as the baseline of every offline-RL method.)
# Ross & Bagnell's argument: off those states the clone's errors are unconstrained, one error leads to
# a state further off, and the cost can grow like $\epsilon T^2$ over a horizon $T$. So the claim is
# *comparative*: **off the demonstrations' manifold, the clone degrades more than the expert does, from
# the same starts.** The expert degrades too (a pole jolted 0.3 rad may be lost whoever balances it);
# only the difference is the clone's.
#
# The design:
# - **The expert**: REINFORCE with a learned baseline (`offline_rl.algos.reinforce`), one per seed, trained
#   until its greedy policy averages >= 495 (cached in the output folder's `cache/`; delete it to retrain).
# - **The clones**: an MLP classifier (64-64, cross-entropy, 2000 steps) on the first 1, 5 and 25 of the
#   expert's greedy episodes (500 steps each). A well-fed clone extrapolates the expert's nearly linear
#   rule far beyond its data; a clone from few demonstrations has seen a thin tube of states.
# - **The jolt**: after reset, the simulator's *state* (cart position and velocity, pole angle and
#   angular velocity) gets $U(-j, j)$ on every component, for $j$ in the sweep below.
# - **Identical starts**: in each seed every policy runs the same seeded episodes, so the same jolts.
# - **The statistic**: a policy's relative drop at jolt $j$ is $1 - L(j)/L(0)$, $L$ the mean episode length.
#   The clone's *excess* drop is its relative drop minus the expert's, per seed (paired: the same starts).
#
# The code that runs: BC's loss, and the jolt.

# %%
show_source(BehavioralCloning.losses, recap.JoltState.reset)

# %%
DEMO_EPISODES = (1, 5, 25)
JOLTS = (0.0, 0.2, 0.4) if args.quick else (0.0, 0.1, 0.2, 0.3, 0.4)
EVAL_EPISODES = 10 if args.quick else 20  # per (policy, jolt, seed), the state jolted
OBSERVATION_EPISODES = 5  # per (policy, jolt, seed), the newsletter's first-observation jolt (it barely matters)
BC_STEPS = 500 if args.quick else 2000
CLIFF_SEEDS = SEEDS[:2] if args.quick else SEEDS  # --quick: 2 seeds (each trains an expert on a fresh folder)
CLIFF_NEED = claims.seeds_needed(len(CLIFF_SEEDS))
jobs = [dict(seed=s, demo_episodes=DEMO_EPISODES, jolts=JOLTS, eval_episodes=EVAL_EPISODES, bc_steps=BC_STEPS,
             observation_episodes=OBSERVATION_EPISODES, device=args.device, cache_dir=str(args.out / "cache"))
        for s in CLIFF_SEEDS]
cliff = run_parallel(recap.bc_cliff_seed, jobs, desc="seeds")  # one worker process per seed, on every core
lengths = recap_claims.cliff_lengths(cliff, JOLTS)  # lengths[where][policy]: (seeds, jolts) mean episode lengths

# %% [markdown]
# ### The claims
# - `expert_reaches_475`: every seed's expert averages >= 475 on 20 fresh, un-jolted episodes.
# - `clone_N_ep_on_manifold`: from normal starts the N-demonstration clone lasts >= 90% of the expert's
#   length, in at least 4 of 5 seeds (2 of 2 with `--quick`; it learned the task where it was shown it).
# - `clone_N_ep_degrades_more_than_expert`, on the excess drop at each jolt $j > 0$ (per seed, so paired): it
#   **holds** at a jolt where the excess's mean - std over seeds is above 0.1 (a tenth of the episode, 50 of 500
#   steps: the smallest excess that would begin to look like a cliff; a consistent excess of a few hundredths is
#   real but small), **fails** there where mean + std is under 0.1, and is otherwise **not resolved**. The claim
#   holds at two jolts or more (one lucky jolt does not make it), fails when fewer than two could still hold, and
#   is otherwise not resolved, naming the smallest gap its seeds could have detected.
# - `observation_jolt_barely_perturbs` (after the box below): at the largest jolt, for every policy, the drop with
#   the newsletter's first-observation jolt is under a quarter of the drop with the state jolted by the same
#   noise, across the seeds' spread (mean ± std of the per-seed difference below 0; fails if the whole band is
#   above).

# %% tags=["harness"]
excess, degrades = recap_claims.report_bc_cliff(report, cliff, lengths, JOLTS, CLIFF_SEEDS, CLIFF_NEED, design=jobs[0])

# %%
report.figure(recap.plot_bc_cliff(JOLTS, lengths, args.out / "bc_cliff.png",
                                  {"state": EVAL_EPISODES, "observation": OBSERVATION_EPISODES}),
              "on the left, how much faster each clone's line falls with the jolt than the expert's (the gap is "
              "the clone's, the fall itself is not); on the right, the first-observation jolt leaves every line "
              "near 500")

# %% [markdown]
# > **Where the newsletter's sketch went wrong: the jolt on the observation.** The newsletter "jolted" the
# > start by adding the noise to the first *observation* it handed the policy, and left the simulator's
# > state as reset made it (`recap.JoltFirstObservation` does exactly that). The policy then acts once on
# > a wrong picture of a state that is still near upright, and from the second step on it sees the true
# > state again: nothing has been moved off the manifold, so nothing degrades. The right panel of the
# > figure is that experiment, with the same noise: flat lines. Test:
# > `tests/test_lesson0.py::test_state_jolt_moves_the_simulator_and_observation_jolt_does_not`.

# %%
show_source(recap.JoltFirstObservation.reset)

# %% tags=["harness"]
state_drop, obs_drop = recap_claims.drops_at_largest_jolt(lengths, JOLTS)  # 1 - L(j)/L(0) per seed, j = JOLTS[-1]
recap_claims.report_observation_jolt(report, state_drop, obs_drop, JOLTS[-1])

# %% [markdown]
# **Reading the result.** Every policy loses length as the jolt grows, the expert included: a start
# with the pole at 0.3 rad and the wrong angular velocity is sometimes unrecoverable, or already past
# CartPole's 0.21 rad limit. What the clone adds to that is the excess drop, and the compounding-error
# argument predicts it is largest for the clone that saw the fewest states. The cell below says what this run
# found. In the recorded full run (`bench/results/lesson_00b_summary.json`, 2026-12-25, 5 seeds; not your run)
# no clone falls off a cliff. With 5 or 25 demonstrations the excess drop is a few hundredths of the episode
# (means 0.00-0.04 over the jolts, seed std 0.01-0.06), so both degrade claims fail: at every jolt but one the
# excess's mean + std stays under 0.1 (the 5-demonstration clone's at j = 0.4 is open). CartPole forgives, and a
# small ReLU network extrapolates the expert's nearly linear rule well beyond the states it was trained on. The
# clone from a single demonstration is a different case: it lasts at least 90% of the expert's length from
# normal starts in only 3 of 5 seeds (`clone_1_ep_on_manifold` fails), and its excess drop, though the largest
# (0.16-0.22), varies between seeds as much as it is large (std 0.18-0.24): its claim is not resolved, and five
# seeds could only have detected an excess above about 0.2.

# %%
recap_claims.print_cliff_verdicts(excess, degrades, JOLTS)

# %% [markdown]
# ## 2. Where compounding error exists: the slippery corridor
#
# CartPole forgives because the expert's rule is nearly linear and a small network extrapolates it. Ross &
# Bagnell's argument needs states where the clone has *no* rule: states the expert seldom visits, reached
# by the clone's own errors. The corridor (`SlipperyCorridor`) has them:
#
# - **The world**: 7 rows by L columns, rows 0 and 6 are lava (the episode ends, return 0), the goal is the
#   last column (return 1), the start the middle row's first cell, a horizon of 3L steps. Every move slips
#   with probability 0.1: it is replaced by one of the 4 moves at random.
# - **The expert**: value iteration with the slip in the model. It keeps right in rows 2-4, and steps away
#   from the lava when a slip puts it in row 1 or 5: those edge rows are where it is seldom seen.
# - **The learner**: the package's `BehavioralCloning` (MLP 64-64, 300 steps), seeing the one-hot of its
#   row next to the one-hot of its column. A row the data never shows is an input the network never
#   trained: it acts there by what the columns and biases say, which is "right", along the lava.
# - **BC**: 10 L expert labels (whole demonstrations from the start, the last cut), so the data per column
#   is the same for every L.
# - **DAgger** with the *same* 10 L labels in 10 rounds: round 0 is demonstrations, each later round runs
#   the current learner for L states, asks the expert what it would have done there, and refits on all
#   labels so far. Many small rounds: the learner is re-taught soon after it finds a new mistake.
# - **The statistic**: success rate over 2000 episodes per policy, the same seeded slips for all three;
#   BC's *excess failure* is the expert's success minus BC's, per column of corridor so that lengths compare.
#   Compounding error is that excess per column growing with L: a constant per-step error would give a
#   constant excess per column. With the slip at 0 nothing leaves the expert's path (the control).
#
# The code that runs: the DAgger loop, and the expert of the corridor.

# %%
show_source(dagger, SlipperyCorridor.expert)

# %%
LENGTHS = (8, 32) if args.quick else (8, 16, 32)
WIDTH, SLIP, LABELS_PER_COLUMN, ROUNDS = 7, 0.1, 10, 10
CORRIDOR_EPISODES = 500 if args.quick else 2000
design = dict(lengths=LENGTHS, width=WIDTH, labels_per_column=LABELS_PER_COLUMN, bc_steps=300,
              eval_episodes=CORRIDOR_EPISODES)
corridor = run_parallel(compounding.corridor_seed, [dict(design, seed=s, slip=SLIP, rounds=ROUNDS) for s in SEEDS],
                        desc="corridor seeds")
control = run_parallel(compounding.corridor_seed, [dict(design, seed=s, slip=0.0, rounds=1) for s in SEEDS],
                       desc="control (no slip)")  # rounds=1: DAgger is BC there, only BC's claim is read

# %% [markdown]
# ### The claims
# Every comparison is paired by seed (the same expert, data and slips on both sides): it **holds** when the first
# is ahead in every seed, **fails** when it cannot be ahead by the gap that matters even at the edge of the
# per-seed differences' spread (mean + std), and is otherwise **not resolved**, with the smallest gap the seeds
# could have detected. The gaps that matter: one step in a hundred for a per-step disagreement (about BC's whole
# error on the expert's states); 0.02 for a success rate (three standard errors of a difference of two rates
# over 2000 episodes, and twice the expert's own failure rate at L = 32).
# - `clone_small_error_on_expert_states`: BC disagrees with the expert on at most 5% of fresh expert states
#   at every L (the whole band mean ± std over seeds under 0.05): a good clone, by the supervised measure.
# - `clone_errs_more_on_its_own_states`: at the longest L, on the states BC itself visits, it disagrees more
#   than twice as often as on the expert's (the covariate shift).
# - `clone_error_compounds`: BC's excess failure per column is larger at the longest L than at the shortest
#   (the gap that matters: 0.02 of success over the longest corridor). Beside it, as a demonstration (not a
#   claim: it is 0 by construction), `control_no_slip_no_compounding`: the same statistic with the slip at 0,
#   where a clone that matches the expert on its path never leaves it.
# - `dagger_beats_bc_same_labels`: at the longest L, DAgger's success is above BC's.
#   `dagger_errs_less_on_its_own_states`: DAgger disagrees less than BC on its own states there.

# %% tags=["harness"]
success = compounding.report_corridor(report, corridor, control)

# %%
report.figure(compounding.plot_corridor(corridor, args.out / "corridor_dagger.png"),
              "on the left, the red BC failure rate climbing away from the black expert's as the corridor grows "
              "while the blue DAgger line stays near it; on the right, BC's solid line (its own states) climbing "
              "while its dashed line (the expert's states) stays near 0")

# %% [markdown]
# **Reading the result.** The clone is an excellent classifier where the expert goes, and the expert's own
# failures barely grow with the corridor. BC's failures grow faster than the corridor: each slip into an
# edge row is a state it was never taught, and there it keeps walking along the lava. In the recorded full
# run (`bench/results/lesson_00b_summary.json`, 2026-12-25, 5 seeds; not your run) the failure rates at L = 8, 16,
# 32 are 0.001, 0.003, 0.010 for the expert and 0.003, 0.013, 0.075 for BC, whose per-step error is 0.8% on the
# expert's states at L = 32 and 5.1% on its own (more than twice the first in every seed), and its excess failure
# per column grows from the shortest corridor to the longest in every seed. DAgger's learner walks into the same
# edge rows in its early rounds, and the expert's labels there are what BC's data lacked: 0.027 at L = 32, and a
# success of 0.973 ± 0.016 against BC's 0.925 ± 0.028, higher in every seed. On its own states DAgger errs less
# than BC on average (1.5% against 5.1%) but not in every seed (seed 2: 3.4% against 2.9%), so
# `dagger_errs_less_on_its_own_states` is not resolved (five seeds could detect only a gap above 0.03).
# The gain is bounded by what the expert itself reaches (the black line), and it is not free: DAgger needs
# an expert to ask while the learner acts, which offline RL, the rest of this course, does not have.

# %% [markdown]
# ## Take-aways
#
# The recorded full run (`bench/results/lesson_00b_summary.json`, 2026-12-25, 5 seeds): of its 13 claims, 8 hold,
# 3 fail (the one-demonstration clone is not on the manifold; the 5- and 25-demonstration clones do not degrade
# more than the expert by a tenth of the episode) and 2 are not resolved (the one-demonstration clone's excess
# drop, and DAgger's error on its own states against BC's); the slip-0 control is a demonstration, not counted.
#
# - Behavioral cloning copies actions on the expert's states; what it does elsewhere is extrapolation.
#   Measure it against the expert from the same starts, and move the real state: a jolted observation is
#   not a jolted state.
# - Compounding error is real where the clone's mistakes lead to states it has no rule for; a small
#   per-step error on the expert's states does not say the clone is good.
# - DAgger fixes it by labelling the learner's own states, with an expert on call. Offline RL has only the
#   log: lesson 1 shows what happens to Q-learning on the actions the log never shows.

# %% tags=["harness"]
report.save()
