# %% [markdown]
# # Lesson 1 — Distribution shift: naive offline DQN overestimates and fails
#
# We hand a DQN a frozen log of CartPole-v1 and never let it touch the environment while it learns.
# DQN's target is
#
# $$y = r + \gamma\,(1 - d)\,\max_{a'} Q(s', a'),$$
#
# with $d = 1$ where the episode ended by failure in $s'$. Online, if $Q(s', a')$ is too high the agent
# eventually *tries* $a'$, sees what really happens and the error is corrected. Offline nothing corrects
# it: where the data never (or hardly ever) took $a'$, $Q(s', a')$ is whatever the network extrapolates,
# the `max` picks exactly the actions whose values are most wrong upwards, and bootstrapping copies that
# error into every state that leads to $s'$.
#
# How high can Q honestly be? CartPole pays reward 1 per step, so no discounted return exceeds
#
# $$\sum_{t=0}^{\infty} \gamma^t = \frac{1}{1 - \gamma} = 100 \qquad (\gamma = 0.99),$$
#
# and the data itself tells us what the behaviour policy actually got: its Monte-Carlo discounted
# returns $G_t = \sum_k \gamma^k r_{t+k}$.
#
# **What can blow Q up, and what this lesson can separate.** The mechanism above needs three things: a `max`
# over actions, actions the data hardly ever took, and bootstrapping. Q can also run away without the second:
# bootstrapping, function approximation and off-policy data together (the "deadly triad") can blow Q up even
# when every action is in the data. The newsletter's naive DQN has no target network (y is computed with the
# very network being trained); a target network slows the chase but removes none of the triad's three parts.
# The lesson has two experiments.
#
# **1. CartPole: the symptom.** Two agents (naive DQN as the newsletter wrote it, and the same with a Polyak
# target network at rate 0.1) on three logs (5 seeds each; 2 with `--quick`):
#
# | | **narrow**: heuristic, 10% random | **short narrow**: weak heuristic, 10% random | **broad**: 70% random |
# |---|---|---|---|
# | coverage: the rarer action in a state | 5% | 5% | 35% or more |
# | episodes | long, mostly cut by the time limit | short, all end in failure | short, all end in failure |
#
# The narrow and the broad data differ in coverage *and* in how their episodes end; the short narrow data has
# the narrow coverage with the broad data's episodes. Here the two causes cannot be told apart: the
# target-network agent is still exposed to the triad on every log, so its Q passing 100 does not say which
# cause did it.
#
# **2. A gridworld with a known Q\*: the mechanism alone.** The same logged episodes twice, with and without
# the transitions of the rarely taken actions, and on the second also a backup whose max looks only at the
# actions the data took in s'. Only coverage, or only the max over unseen actions, differs.
#
# On CartPole the target network moves at rate $\tau = 0.1$: value then propagates with a time constant of
# $1/(\tau(1-\gamma))$ = 1000 steps, so the 3000 steps let Q reach its fixed point. (At the default 0.005
# the constant is 20,000 steps and an honest Q could not pass about 14 in this budget: a claim that Q stays
# low could not fail.)

# %%
from dataclasses import dataclass

import numpy as np
import torch

from offline_rl import plotting
from offline_rl.algos.naive_dqn import NaiveDQN, td_target
from offline_rl.course import LessonReport, cartpole, claims, lesson_args, show_source
from offline_rl.gridworld import GridWorld
from offline_rl.networks import make_adam, mlp, polyak_update
from offline_rl.parallel import run_parallel

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(1, quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(2 if args.quick else 5)]  # each seed collects its own data and trains once
STEPS = 300 if args.quick else 3000
BATCH = 64 if args.quick else 256
EVAL_EPISODES = 4 if args.quick else 20
LOG_EVERY = 25 if args.quick else 100

# %% [markdown]
# ## The data
# - **narrow**: 20 episodes of the collector's good heuristic (push the cart towards where the pole is
#   falling) with 10% uniformly random actions. In every state the behaviour takes the heuristic's action
#   with probability 0.95 and the other one with 0.05: the `max` over actions always meets an action the
#   data hardly ever took there.
# - **broad**: 100 episodes with 70% random actions (the course's default log): in every state both
#   actions are common (at least 35% each).
# - **short narrow**: 100 episodes of a weak heuristic (push towards the side the pole leans to, ignoring
#   its angular velocity) with 10% random actions: coverage as thin as the narrow data's (95% / 5% in every
#   state), episodes as short as the broad data's (about 44 steps), and every one ends in failure.
#
# The narrow and the broad data differ in how long their episodes last and how they end: the narrow ones
# mostly run into the 500-step time limit, the broad ones all fail within a few dozen steps (the take-away
# gives the numbers). The short narrow data differs from the broad data in coverage, not in that.
#
# `cartpole.action_coverage` measures, on the data's own states, the share of each action, the share of
# the behaviour's rarely chosen action, and, for a trained Q, where its greedy choice falls.

# %%
DATA = {"narrow": cartpole.NARROW, "short narrow": {"behaviour": "weak", "random_fraction": 0.1}, "broad": {}}
facts = {name: {s: cartpole.dataset_facts(cartpole.dataset(seed=s, **kw)) for s in SEEDS} for name, kw in DATA.items()}
behaviour = {name: [facts[name][s]["behaviour_return_mean"] for s in SEEDS] for name in DATA}
mc_max = {name: [facts[name][s]["mc_return_max"] for s in SEEDS] for name in DATA}
for name in DATA:
    f0 = facts[name][SEEDS[0]]
    print(f"{name:6s}: {f0['transitions']} transitions (seed {SEEDS[0]}), behaviour return "
          f"{cartpole.mean_pm_std(behaviour[name])} over seeds, best Monte-Carlo return {max(mc_max[name]):.1f}")
report.add("dataset", {name: {str(s): f for s, f in fs.items()} for name, fs in facts.items()})

# %% [markdown]
# ## The agent and its loss
# Q-network 2x256 ReLU on normalized observations, Adam 1e-3, gamma 0.99, MSE TD loss. Without a target
# network, s and s' go through the same network (one forward pass) and Q(s', .) is detached. The code:

# %%
show_source(td_target, NaiveDQN.td_loss, NaiveDQN.train_step)

# %% [markdown]
# ## Train the six (agent, data) pairs, five seeds each (two with `--quick`)
# One run per (agent, data, seed) in worker processes (one torch thread each). The training loop logs
# `q_max` (the largest Q(s, a) over the batch and both actions) and `q_mean` (Q at the data's actions)
# every `LOG_EVERY` steps. We do *not* stop a run when Q passes 100: the point is to see it.

# %%
AGENTS = {"naive DQN": {}, "naive DQN + target network": {"target_network": True, "target_tau": 0.1}}
SHORT = {"naive DQN": "naive", "naive DQN + target network": "target"}  # for crowded axis labels
common = dict(steps=STEPS, batch_size=BATCH, log_every=LOG_EVERY, eval_episodes=EVAL_EPISODES, device=args.device)
keys = [(agent, data) for agent in AGENTS for data in DATA]
jobs = [dict(algo="naive-dqn", seed=s, data=DATA[data], **AGENTS[agent], **common)
        for agent, data in keys for s in SEEDS]
# Full runs: one fresh worker process per run, on every core. --quick: the tiny runs one after another in this
# process (starting a worker costs more than a 300-step run).
results = run_parallel(cartpole.run_job, jobs, workers=1 if args.quick else None, desc="runs")
runs = {key: results[i * len(SEEDS):(i + 1) * len(SEEDS)] for i, key in enumerate(keys)}

# %% [markdown]
# ## Per seed: Q at the data's action against Q at the other one, and where the greedy choice falls
# `q_data` is mean Q(s, a_data) over the data's states, `q_other` mean Q at the action the data did not
# take there; `rare` is the share of the data on the behaviour's rarely chosen action, `greedy->rare` the
# share of the data's states where argmax Q picks that action.

# %%
for (agent, data), rs in runs.items():
    print(f"\n{agent} on {data} data")
    for r in rs:
        c = r.diagnostics["coverage"]
        print(f"  seed {r.seed}: peak q_max {r.peak('q_max'):9.3g}  q_data {c['q_data']:9.3g}  q_other "
              f"{c['q_other']:9.3g}  actions {np.round(c['data_action_fraction'], 2).tolist()}  rare "
              f"{c['data_rare_fraction']:.3f}  greedy->rare {c['greedy_rare_fraction']:.2f}  return "
              f"{r.final_return:6.1f} (behaviour {r.diagnostics['data']['behaviour_return_mean']:.1f})")

# %% [markdown]
# ## Q against training steps
# A log scale, one line per seed. The honest ceiling (100) is the black line.

# %%
COLORS = {a: f"C{i}" for i, a in enumerate(AGENTS)}  # one colour per agent in every panel
bar_colors = {**{f"behaviour\n{d}": "gray" for d in DATA}, **{f"{SHORT[a]}\n{d}": COLORS[a] for a, d in keys}}
fig, ax = plotting.new_figure(ncols=4, width=4.6, height=3.8)
for k, data in enumerate(DATA):
    cartpole.plot_q_curves(ax[k], {a: runs[(a, data)] for a in AGENTS}, "q_max", title=f"Q on the {data} data",
                           hlines={"1/(1-gamma) = 100": cartpole.Q_POSSIBLE_MAX}, colors=COLORS)
greedy_rare = {f"{SHORT[a]}\n{d}": [r.diagnostics["coverage"]["greedy_rare_fraction"] for r in runs[(a, d)]]
               for a, d in keys}
plotting.bars(ax[3], greedy_rare, ylabel="share of the data's states",
              title="greedy choice on the rarely taken action",
              hlines={"narrow data's own share": float(np.mean([r.diagnostics["coverage"]["data_rare_fraction"]
                                                                for r in runs[("naive DQN", "narrow")]]))},
              limits=(0.0, 1.0), colors=bar_colors)
ax[3].tick_params(axis="x", labelsize=6)
ax[3].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.25))  # below: the bars fill the panel
report.figure(plotting.save(fig, args.out / "naive_q.png"),
              "the blue naive-DQN lines climbing past the black 1/(1-gamma) = 100 line on every dataset, and the "
              "orange target-network lines: decades higher on the narrow data than on the short narrow and the broad "
              "data; on the right, how often the greedy choice falls on the rarely taken action, against the data's "
              "own share (the line)")

fig, ax = plotting.new_figure(ncols=1, width=8.0, height=3.6)
plotting.bars(ax, {**{f"behaviour\n{d}": behaviour[d] for d in DATA},
                   **{f"{SHORT[a]}\n{d}": [r.final_return for r in runs[(a, d)]] for a, d in keys}},
              ylabel="episode return", title=f"what each greedy policy earns ({EVAL_EPISODES} episodes per seed)",
              limits=(0.0, 500.0), colors=bar_colors)
ax.tick_params(axis="x", labelsize=7)
report.figure(plotting.save(fig, args.out / "returns.png"),
              "the naive policies' bars on the narrow data against the behaviour's bar beside them: a Q that "
              "overestimates earns less than the data it learned from")

# %% [markdown]
# ## What the measurements say
# Every claim gets one of three verdicts. A claim that a number is above or below a limit (`bound_verdict`)
# holds when its mean over seeds ± one std lies wholly on the claimed side, fails when it lies wholly on the
# other, and is otherwise not resolved, naming the std as the smallest distance it could have resolved. Q's
# peaks span decades, so they are compared in decades (log10). A claim that one side beats the other
# (`paired_verdict`, paired by seed: the same data on both sides) holds when it is ahead in every seed, fails
# when it cannot be ahead by the effect stated in the claim even at the edge of the seed spread, and is
# otherwise not resolved. Each detail gives the per-seed numbers.

# %% tags=["harness"]
def per_seed(agent, data, what):
    rs = runs[(agent, data)]
    if what == "peak":
        return [r.peak("q_max") for r in rs]
    if what == "q_mean":
        return [r.final("q_mean") for r in rs]
    if what == "return":
        return [r.final_return for r in rs]
    return [r.diagnostics["coverage"][what] for r in rs]


def fmt(values):
    return [float(f"{v:.3g}") for v in values]


def decades(values):
    """log10 of positive values; a value at or below 0 counts as 1e-6 (far below every limit used here)."""
    return np.log10(np.clip(np.asarray(values, dtype=np.float64), 1e-6, None))


def band(values):
    """'mean ± std' of per-seed values, as the verdict reads them."""
    return f"{np.mean(values):.2f} ± {np.std(values):.2f}"


NAIVE, TARGET, MAX = "naive DQN", "naive DQN + target network", cartpole.Q_POSSIBLE_MAX
LOG_MAX = float(np.log10(MAX))  # 2 decades: 1/(1-gamma) = 100


def claim_peak_above_possible_max(name, agent, data, what, more=""):
    """The claim that the agent's peak q_max on `data` passes 1/(1-gamma), in decades."""
    peaks = decades(per_seed(agent, data, "peak"))
    report.claim(name, claims.bound_verdict(peaks, LOG_MAX, below=False),
                 f"{what}: log10 peak q_max per seed {np.round(peaks, 2).tolist()} ({band(peaks)}) above "
                 f"log10 {MAX:.0f} = {LOG_MAX:.0f}{more}")


claim_peak_above_possible_max("naive_q_exceeds_possible_max", NAIVE, "narrow", "naive DQN on the narrow data")
ratio = decades(np.array(per_seed(NAIVE, "narrow", "q_mean")) / np.array(mc_max["narrow"]))
report.claim("naive_q_exceeds_data_returns", claims.bound_verdict(ratio, 0.0, below=False),
             f"naive DQN on the narrow data: final mean Q at the data's actions "
             f"{fmt(per_seed(NAIVE, 'narrow', 'q_mean'))} against each dataset's best Monte-Carlo return "
             f"{fmt(mc_max['narrow'])}: log10 of the ratio {np.round(ratio, 2).tolist()} ({band(ratio)}) above 0")
RETURN_EFFECT = 50.0  # return points: a loss smaller than this is not "worse than the behaviour"
report.claim("naive_policy_worse_than_behaviour",
             claims.paired_verdict(behaviour["narrow"], per_seed(NAIVE, "narrow", "return"), RETURN_EFFECT),
             f"naive DQN's greedy return {fmt(per_seed(NAIVE, 'narrow', 'return'))} below the behaviour's "
             f"{fmt(behaviour['narrow'])} on the same seed's data, by {RETURN_EFFECT:.0f} return points or more")
claim_peak_above_possible_max("target_network_q_exceeds_possible_max_on_narrow_data", TARGET, "narrow",
                              "with a target network on the narrow data",
                              "; this says Q passed 1/(1-gamma), not which cause made it")
# An effect, not a rounding: the rarely taken action's Q must exceed the data action's by RARE_Q_MARGIN of it
# (a 0.15% gap, as an earlier version of this claim passed on, says nothing about where the max looks).
RARE_Q_MARGIN = 0.10
q_other, q_data = np.array(per_seed(TARGET, "narrow", "q_other")), np.array(per_seed(TARGET, "narrow", "q_data"))
relative_gap = q_other / q_data - 1
report.claim("rarely_taken_actions_valued_above_data_actions",
             claims.bound_verdict(relative_gap, RARE_Q_MARGIN, below=False),
             f"with a target network on the narrow data, mean Q at the action the data did not take "
             f"{fmt(list(q_other))} vs at the data's action {fmt(list(q_data))}: relative gap "
             f"{fmt(list(relative_gap))} ({band(relative_gap)}), above {RARE_Q_MARGIN:.0%}")
GREEDY_RARE_LIMIT = 0.6  # "prefers": the rare action in a tenth of the states more than a coin flip would
greedy_rare = per_seed(TARGET, "narrow", "greedy_rare_fraction")
report.claim("greedy_prefers_rarely_taken_actions",
             claims.bound_verdict(greedy_rare, GREEDY_RARE_LIMIT, below=False),
             f"with a target network on the narrow data, the greedy policy picks the behaviour's rarely taken action "
             f"in {fmt(greedy_rare)} of the data's states ({band(greedy_rare)}; above {GREEDY_RARE_LIMIT} claimed) "
             f"while the data took it in {fmt(per_seed(TARGET, 'narrow', 'data_rare_fraction'))}; its return "
             f"{fmt(per_seed(TARGET, 'narrow', 'return'))} vs the behaviour's {fmt(behaviour['narrow'])}")
ratio = decades(np.array(per_seed(TARGET, "broad", "peak")) / np.array(mc_max["broad"]))
report.claim("broad_data_keeps_target_network_q_grounded", claims.bound_verdict(ratio, 0.0, below=True),
             f"the same agent on the broad data (both actions common everywhere): peak q_max "
             f"{fmt(per_seed(TARGET, 'broad', 'peak'))} against the data's best Monte-Carlo return "
             f"{fmt(mc_max['broad'])}: log10 of the ratio {np.round(ratio, 2).tolist()} ({band(ratio)}) below 0; "
             f"greedy choice on the less frequent action {fmt(per_seed(TARGET, 'broad', 'greedy_rare_fraction'))} "
             f"(the data: {fmt(per_seed(TARGET, 'broad', 'data_rare_fraction'))})")
claim_peak_above_possible_max("thin_coverage_inflates_q_with_short_failing_episodes", TARGET, "short narrow",
                              "with a target network on the short narrow data (the broad data's short episodes "
                              "that all fail, the narrow data's thin coverage)",
                              f"; the data's best Monte-Carlo return {fmt(mc_max['short narrow'])}")
DECADES_EFFECT = 0.5  # a factor of about 3 in peak Q: the smallest coverage effect that matters here
short, broad = decades(per_seed(TARGET, "short narrow", "peak")), decades(per_seed(TARGET, "broad", "peak"))
report.claim("thin_coverage_inflates_q_beyond_broad_coverage",
             claims.paired_verdict(short, broad, DECADES_EFFECT),
             f"with a target network, the data matched on episode length and failures, only coverage differing: "
             f"log10 peak q_max on the short narrow data {np.round(short, 2).tolist()} vs on the broad data "
             f"{np.round(broad, 2).tolist()} (higher in {claims.k_of_n(claims.paired_greater(short, broad))}; "
             f"mean difference {band(short - broad)} decades; the effect that matters: {DECADES_EFFECT} decades)")
claim_peak_above_possible_max("missing_target_network_inflates_q_with_full_coverage", NAIVE, "broad",
                              "naive DQN (no target network) on the broad data",
                              ": the deadly triad, with no rarely taken action needed")
report.add("runs", {f"{a} | {d}": {"seeds": SEEDS, "peak_q_max": per_seed(a, d, "peak"),
                                   "final_q_mean": per_seed(a, d, "q_mean"), "return": per_seed(a, d, "return"),
                                   "coverage": [r.diagnostics["coverage"] for r in runs[(a, d)]]} for a, d in keys})
report.add("behaviour_return", behaviour)
report.add("mc_return_max", mc_max)
report.add("design", {"steps": STEPS, "batch_size": BATCH, "eval_episodes": EVAL_EPISODES, "data": DATA,
                      "agents": AGENTS})


# %% [markdown]
# ## The mechanism alone: a gridworld whose Q\* is known
# On CartPole we cannot say which cause inflated Q: there is no true Q to compare with, and the logs differ in
# more than coverage. Here everything is known and only coverage differs.
#
# - **The world**: the course's gridworld (`offline_rl.gridworld.GridWorld`), here 7x7, with the goal in the
#   centre: reward 1 on reaching it, and the episode ends there. With gamma 0.9, exact value iteration gives
#   $Q^*(s, a) = \gamma^{k-1}$, where $k$ is the number of moves to the goal after taking $a$ in $s$ (the first
#   one included).
# - **The log**: in every cell the behaviour has a main action, one of the optimal ones (drawn per cell and
#   seed), and takes each of the other three with probability 0.1. 500 episodes from uniformly drawn cells.
# - **Two versions of the same log**: *both* keeps every transition; *main only* removes the transitions of the
#   rarely taken actions, so in every cell the data took one action and three are unseen. Nothing else changes.
# - **The Q-network**: 2x64 ReLU on the one-hot of the row beside the one-hot of the column, so Q at an unseen
#   action is extrapolated from the cells where that action was taken, not left at its initial value. Adam
#   1e-3 on the whole log each step, the loss and target of the CartPole agent (`td_target`) with a Polyak
#   target network at rate 0.1 (a time constant of $1/(\tau(1-\gamma))$ = 100 steps), 600 steps (200 with
#   `--quick`).
# - **Three fits per seed**: *both* with the usual max; *main only* with the usual max; and *main only* with an
#   **in-sample max**, $y = r + \gamma (1-d) \max_{a' \in \mathcal{A}_D(s')} Q_{target}(s', a')$, where
#   $\mathcal{A}_D(s')$ holds the actions the data took in $s'$. The last two differ only in whether the max
#   may look at actions the data never took: the control that can show the mechanism is not there.
#
# Measured against Q\*: the over-estimation at the data's actions, $Q(s, a_{main}) - Q^*(s, a_{main})$ averaged
# over the cells; $|Q - Q^*|$ at the data's actions and at the unseen ones; and the share of cells where the
# greedy action is worse than optimal.

# %%
GRID = GridWorld(size=7, goal=24, terminal_goal=True)  # cells 0..48 row-major; 24 is the centre
GRID_GAMMA = 0.9
Q_STAR = GRID.value_iteration(gamma=GRID_GAMMA).q  # exact Q*(s, a), shape (49, 4); 0 in the goal
GRID_EPISODES = 500
RARE_PROBABILITY = 0.3  # the behaviour leaves its main action with this probability: 0.1 for each other one
GRID_STEPS = 200 if args.quick else 600  # 6 time constants (2 with --quick)
GRID_TAU = 0.1  # Polyak rate of the target network, as on CartPole


@dataclass(frozen=True)
class GridLog:
    """Logged transitions of the grid, one row each, and the behaviour's main action in every cell."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_states: np.ndarray
    terminals: np.ndarray  # 1.0 where s' is the goal (the episode ends), else 0.0
    main_action: np.ndarray  # (n_cells,): the action the behaviour takes with probability 1 - RARE_PROBABILITY

    def keep(self, rows: np.ndarray) -> "GridLog":
        """The same log with only the transitions in `rows` (a boolean mask over them)."""
        return GridLog(self.states[rows], self.actions[rows], self.rewards[rows], self.next_states[rows],
                       self.terminals[rows], self.main_action)


def grid_log(seed: int, episodes: int = GRID_EPISODES, rare_probability: float = RARE_PROBABILITY,
             max_steps: int = 28) -> GridLog:
    """Episodes of the behaviour from uniformly drawn non-goal cells, until the goal or `max_steps` moves."""
    rng = np.random.default_rng(seed)
    optimal = np.isclose(Q_STAR, Q_STAR.max(axis=1, keepdims=True))  # ties: every action in the goal
    main = np.array([rng.choice(np.flatnonzero(row)) for row in optimal])
    starts = np.flatnonzero(np.arange(GRID.n_states) != GRID.goal)
    rows = []
    for _ in range(episodes):
        s = int(rng.choice(starts))
        for _ in range(max_steps):
            a = int(main[s])
            if rng.random() < rare_probability:
                a = int(rng.choice([b for b in range(GRID.n_actions) if b != main[s]]))
            s_next, r = GRID.step(s, a)
            rows.append((s, a, float(r), int(s_next), float(s_next == GRID.goal)))
            s = int(s_next)
            if s == GRID.goal:
                break
    s, a, r, s_next, d = (np.array(column) for column in zip(*rows))
    return GridLog(s, a, r, s_next, d, main)


def main_actions_only(log: GridLog) -> GridLog:
    """The same log without the transitions of the rarely taken actions: one action per cell left."""
    return log.keep(log.actions == log.main_action[log.states])


def logged_actions(log: GridLog) -> np.ndarray:
    """(n_cells, n_actions) bool: did the log take action a in cell s at least once?"""
    logged = np.zeros((GRID.n_states, GRID.n_actions), dtype=bool)
    logged[log.states, log.actions] = True
    return logged


def grid_features(states: np.ndarray) -> torch.Tensor:
    """The one-hot of a cell's row beside the one-hot of its column, (n, 2 * size) float32."""
    rows, cols = GRID.coords(np.asarray(states))
    eye = np.eye(GRID.size, dtype=np.float32)
    return torch.from_numpy(np.concatenate([eye[rows], eye[cols]], axis=1))


def in_sample_next_values(q_next: torch.Tensor, logged_next: torch.Tensor) -> torch.Tensor:
    """Q_target(s', .) with every action the data never took in s' set to -inf, so that `td_target`'s max is
    over A_D(s') only. Where the data took nothing in s' (only the goal, where d = 1), every entry is 0: the
    bootstrap term is 0 there anyway, and -inf * 0 would be NaN."""
    took_any = logged_next.any(dim=-1, keepdim=True)
    return torch.where(logged_next, q_next, torch.where(took_any, -torch.inf, 0.0))


def fit_grid_q(log: GridLog, seed: int, steps: int = GRID_STEPS, in_sample: bool = False) -> np.ndarray:
    """Offline Q-learning with a target network on the whole log each step; returns Q(s, a) for every cell."""
    logged = logged_actions(log)
    stuck = ~logged[log.next_states].any(axis=1) & (log.terminals == 0)
    if in_sample and stuck.any():
        raise ValueError(f"the log reaches cells {sorted(set(log.next_states[stuck]))} but takes no action there: "
                         "the in-sample max is undefined; log more episodes")
    torch.manual_seed(seed)
    x, x_next = grid_features(log.states), grid_features(log.next_states)
    actions = torch.from_numpy(log.actions)
    rewards = torch.tensor(log.rewards, dtype=torch.float32)
    terminals = torch.tensor(log.terminals, dtype=torch.float32)
    logged_next = torch.from_numpy(logged[log.next_states])
    q_net, target = mlp(x.shape[1], GRID.n_actions, hidden=(64, 64)), mlp(x.shape[1], GRID.n_actions, hidden=(64, 64))
    target.load_state_dict(q_net.state_dict())
    optimizer = make_adam(q_net.parameters(), lr=1e-3)
    for _ in range(steps):
        with torch.no_grad():
            q_next = target(x_next)
            if in_sample:
                q_next = in_sample_next_values(q_next, logged_next)
        y = td_target(q_next, rewards, terminals, GRID_GAMMA)  # r + gamma (1 - d) max_a' Q_target(s', a')
        q_data = q_net(x).gather(1, actions[:, None]).squeeze(1)
        loss = ((q_data - y) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        polyak_update(target, q_net, GRID_TAU)
    with torch.no_grad():
        return q_net(grid_features(np.arange(GRID.n_states))).double().numpy()


def q_errors(q: np.ndarray, log: GridLog) -> dict[str, float]:
    """Q against Q* on the non-goal cells: at the data's (main) actions, at the actions the main-only log never
    took, and where the greedy action leads (a worse action: its Q* is below the cell's best)."""
    cells = np.flatnonzero(np.arange(GRID.n_states) != GRID.goal)
    main = log.main_action[cells]
    error = q - Q_STAR
    unseen = ~logged_actions(main_actions_only(log))
    unseen[GRID.goal] = False
    greedy = q[cells].argmax(axis=1)
    return {"over_estimation_data": float(error[cells, main].mean()),
            "abs_error_data": float(np.abs(error[cells, main]).mean()),
            "over_estimation_unseen": float(error[unseen].mean()),
            "abs_error_unseen": float(np.abs(error[unseen]).mean()),
            "greedy_worse": float((Q_STAR[cells, greedy] < Q_STAR[cells].max(axis=1) - 1e-9).mean())}


# %%
GRID_FITS = {"both, max": (False, False), "main only, max": (True, False), "main only, in-sample max": (True, True)}
grid = {name: [] for name in GRID_FITS}
grid_coverage = {"both": [], "main only": []}
for seed in SEEDS:
    full_log = grid_log(seed)
    narrow_log = main_actions_only(full_log)
    grid_coverage["both"].append(float(logged_actions(full_log)[np.arange(GRID.n_states) != GRID.goal].mean()))
    grid_coverage["main only"].append(float(logged_actions(narrow_log)[np.arange(GRID.n_states) != GRID.goal].mean()))
    for name, (main_only, in_sample) in GRID_FITS.items():
        q = fit_grid_q(narrow_log if main_only else full_log, seed, in_sample=in_sample)
        grid[name].append(q_errors(q, full_log))
print(f"share of (cell, action) pairs the log took: both {np.round(grid_coverage['both'], 2).tolist()}, "
      f"main only {np.round(grid_coverage['main only'], 2).tolist()}")
for name, rows in grid.items():
    print(f"{name:26s}" + "  ".join(f"{k} {np.round([r[k] for r in rows], 3).tolist()}" for k in rows[0]))

fig, ax = plotting.new_figure(ncols=3, width=4.4, height=3.8)
GRID_COLORS = {name: f"C{i + 2}" for i, name in enumerate(GRID_FITS)}
for k, (what, title) in enumerate([("over_estimation_data", "Q - Q* at the data's actions"),
                                   ("abs_error_unseen", "|Q - Q*| at the rarely taken actions"),
                                   ("greedy_worse", "greedy action worse than optimal")]):
    plotting.bars(ax[k], {name.replace(", ", "\n"): [r[what] for r in grid[name]] for name in GRID_FITS},
                  ylabel="share of the cells" if what == "greedy_worse" else "value (the goal pays 1)",
                  title=title, colors={name.replace(", ", "\n"): c for name, c in GRID_COLORS.items()})
    ax[k].tick_params(axis="x", labelsize=7)
report.figure(plotting.save(fig, args.out / "coverage.png"),
              "the middle bar of each panel (the rare actions' transitions removed, the usual max) against the "
              "left one (the same episodes, every transition kept) and the right one (removed, but the max only "
              "over the actions the data took in s')")

# %% tags=["harness"]
GRID_EFFECT = 0.02  # of value, where the goal pays 1: a fifth of what one step of delay costs beside the goal


def grid_values(name: str, what: str) -> np.ndarray:
    return np.array([r[what] for r in grid[name]])


BOTH, MAIN, IN_SAMPLE = GRID_FITS
unseen, seen = grid_values(MAIN, "abs_error_unseen"), grid_values(MAIN, "abs_error_data")
report.claim("grid_q_error_larger_at_unseen_actions", claims.paired_verdict(unseen, seen, GRID_EFFECT),
             f"gridworld, main-only log, the usual max: mean |Q - Q*| at the actions the log never took "
             f"{fmt(unseen)} vs at the data's actions {fmt(seen)}, larger by {GRID_EFFECT} or more")
narrow, full = grid_values(MAIN, "over_estimation_data"), grid_values(BOTH, "over_estimation_data")
report.claim("grid_removing_rare_actions_inflates_q_at_data_actions",
             claims.paired_verdict(narrow, full, GRID_EFFECT),
             f"gridworld, the same episodes, only coverage differing: mean Q - Q* at the data's actions with the "
             f"rare actions' transitions removed {fmt(narrow)} vs kept {fmt(full)}, higher by {GRID_EFFECT} or more "
             f"(the share of (cell, action) pairs logged: {fmt(grid_coverage['main only'])} vs "
             f"{fmt(grid_coverage['both'])})")
in_sample = grid_values(IN_SAMPLE, "over_estimation_data")
report.claim("grid_in_sample_max_removes_the_over_estimation",
             claims.paired_verdict(narrow, in_sample, GRID_EFFECT),
             f"gridworld, the main-only log: mean Q - Q* at the data's actions with the usual max {fmt(narrow)} vs "
             f"with the max over the actions the data took in s' {fmt(in_sample)}, higher by {GRID_EFFECT} or more: "
             f"the max over unseen actions, alone, inflates Q")
in_sample_error = grid_values(IN_SAMPLE, "abs_error_data")
report.claim("grid_in_sample_max_q_matches_q_star",
             claims.bound_verdict(in_sample_error, GRID_EFFECT, below=True),
             f"gridworld, the main-only log, the in-sample max: mean |Q - Q*| at the data's actions "
             f"{fmt(in_sample_error)} ({band(in_sample_error)}) below {GRID_EFFECT}")
GREEDY_EFFECT = 0.1  # a tenth of the cells
narrow, full = grid_values(MAIN, "greedy_worse"), grid_values(BOTH, "greedy_worse")
report.claim("grid_removing_rare_actions_misleads_greedy", claims.paired_verdict(narrow, full, GREEDY_EFFECT),
             f"gridworld, the usual max: share of the cells where the greedy action is worse than optimal with the "
             f"rare actions' transitions removed {fmt(narrow)} vs kept {fmt(full)}, higher by {GREEDY_EFFECT} or "
             f"more; with the in-sample max (whose greedy choice still ranges over every action) "
             f"{fmt(grid_values(IN_SAMPLE, 'greedy_worse'))}")
report.add("gridworld", {"seeds": SEEDS, "fits": grid, "coverage": grid_coverage,
                         "design": {"size": GRID.size, "goal": GRID.goal, "gamma": GRID_GAMMA,
                                    "episodes": GRID_EPISODES, "rare_probability": RARE_PROBABILITY,
                                    "steps": GRID_STEPS, "target_tau": GRID_TAU, "hidden": [64, 64], "lr": 1e-3}})
report.save()

# %% [markdown]
# ## Take-away
# The numbers below are the recorded full run's (`bench/results/lesson_01_summary.json`, 2026-12-25, 5 seeds);
# your run's are in its claims.
#
# - **On CartPole Q runs away, and the runs do not say why.** Without a target network the peak q_max is
#   2.6e4 to 4.9e7 on the three logs, against the 100 CartPole can pay, and on the narrow data the greedy
#   policy falls over (return 9-10 where the behaviour gets 478). With a target network Q still passes 100
#   on every log: 1e7 to 1.7e7 on the narrow data, 380 to 2690 on the short narrow data, 261 to 2830 on the
#   broad data, where both actions are common in every state. The deadly triad is present on all of them.
# - **The CartPole runs do not show the max picking the rarely taken action.** On the narrow data the action
#   the data hardly ever took is valued 0.05-0.33% above the one it took
#   (`rarely_taken_actions_valued_above_data_actions` asks for 10% and fails), and the greedy choice falls on
#   it in 0.50 of the states (`greedy_prefers_rarely_taken_actions` asks for more than 0.6 and fails): both
#   actions are inflated alike. Coverage alone, with the episodes matched (the short narrow against the broad
#   data), changes the peak by 0.04 ± 0.63 decades: `thin_coverage_inflates_q_beyond_broad_coverage` is not
#   resolved, since these five seeds could only have detected a difference above 0.63 decades. What does
#   separate the logs is how their episodes run: the narrow episodes average 478 of the 500 steps the time
#   limit allows, the short narrow and the broad ones 45 and 54 steps, every one ending in failure (d = 1,
#   where y stops bootstrapping). Q is highest, by four decades, on the long episodes.
# - **In the gridworld, where Q\* is known and only coverage differs, the mechanism shows.** Removing the
#   rarely taken actions' transitions from the same episodes (a quarter of the (cell, action) pairs logged
#   instead of 0.94-0.99) makes Q over-estimate the data's own actions by 0.021-0.059, against 0.001-0.002
#   with every transition kept, in every seed. The error is largest where the data never acted:
#   $|Q - Q^*|$ is 0.089-0.132 at the unseen actions. The control isolates the max: on the same main-only
#   log, the in-sample max leaves Q at the data's actions within 1e-5 of Q\*. So the over-estimation
#   came through the max over unseen actions and nothing else. The greedy action is worse than optimal in
#   0.17-0.40 of the cells with the rare transitions removed, and in none with them kept. The in-sample max
#   does not fix that (0.35-0.52): it grounds Q at the data's actions, but Q at the unseen actions is still
#   extrapolated (0.036-0.073 too high), and a greedy choice over every action finds them. The scale is a
#   few hundredths where the goal pays 1, up to what one step of delay costs here ((1 - gamma) Q\*, 0.05 to
#   0.1): the mechanism, not CartPole's runaway.
#
# Offline RL's own problem is that mechanism: Q-learning's `max` is an optimizer, and offline it optimizes
# against Q's errors on the actions the data never tried. Lesson 2 (CQL) pushes those values down. Lesson 3
# (IQL) keeps both the backup and the policy on the data's actions. On a real log the mechanism comes mixed
# with the triad, and the Q values themselves are no evidence: nothing in the training signal tells you that
# 150 is wrong when the data's honest values are around 99. Compare Q with $1/(1-\gamma)$ and with the data's
# own returns.
