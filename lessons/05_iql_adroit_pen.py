# %% [markdown]
# # Lesson 5 — IQL on the Adroit hand pen: when does offline RL beat (filtered) imitation?
#
# A 24-joint robot hand must spin a pen to a target orientation (gymnasium-robotics `AdroitHandPen-v1`,
# MuJoCo). We never touch the robot: we learn from recorded episodes with continuous-action Implicit
# Q-Learning, following Minari's TorchRL IQL tutorial step by step (its protocol: 50,000 iterations, an
# evaluation of 20 episodes every 1,000, 100 final episodes), with this package's own from-scratch parts.
#
# The question of the lesson: when is a value function worth it, against copying the data? Copying comes in
# two strengths: behavioural cloning (BC) copies every action, and *filtered* BC (%BC, the Decision
# Transformer paper's control) copies only the best quarter of the episodes by return. Three datasets of
# 100-step episodes, each recorded with the same DAPG expert and a "medium" policy (the expert's network
# with perturbed weights: the same states, worse actions), give three answers to test (local stand-ins,
# rolled out with the DAPG pen policy of aravindr93/hand_dapg; a learner online uses the public sets below):
# - **expert** (`dapg/pen/expert-25ep-v0`, 25 expert episodes): imitation is optimal; nothing should beat BC.
# - **mixed between episodes** (`dapg/pen/mixed-v0`, 25 expert among 75 medium episodes, shuffled, unlabelled):
#   the return tells the good episodes from the bad ones, so %BC should be enough.
# - **mixed within episodes** (`dapg/pen/switch-v0`: every episode alternates expert and medium segments of
#   5-20 steps): every episode's return is middling, so filtering cannot find the good steps; only a
#   per-step judgement, Q(s, a) against V(s), can. Here IQL should beat %BC.
# Section 5 reads the 3-seed table of BC, %BC, IQL and the Decision Transformer on all three (the bench
# record) and checks those three predictions; the claims print what held.
#
# Public data that plays the same roles (Minari, for learners online): `D4RL/pen/expert-v2` (expert
# demonstrations), `D4RL/pen/cloned-v2` (a BC policy's rollouts mixed with the demonstrations) and
# `D4RL/pen/human-v2` (25 human demonstrations, the tutorial's data). CORL measured, on the D4RL v1 versions
# (last score, about 4 seeds; the corl-team/CORL README's Adroit table): pen-expert BC 109.7, 10%BC 115.0, IQL
# 128.1, DT 116.4; pen-cloned BC 51.9, 10%BC 46.7, IQL 83.4, DT 64.4; pen-human BC 71.0, 10%BC 27.0, IQL 78.5,
# DT 67.7. Those are other data, networks and budgets (1M steps): not numbers this lesson reproduces.
#
# 1. the data and the environment it was recorded in (this run's data, printed),
# 2. the replay buffer (float32 tensors, batches sampled without replacement),
# 3. the three IQL losses and BC's one, as the code runs them,
# 4. BC and IQL trained here side by side (seeds over the cores), and why IQL's losses climb,
# 5. three datasets, one question: BC, %BC, IQL and the DT over seeds (read from the bench record),
# 6. what IQL's advantage weights do with the good and the bad episodes,
# 7. the two knobs: the inverse temperature beta and the expectile tau, 3 seeds a cell at the full budget,
# 8. a rendered episode, and the take-away.
#
# Run it as `offline-rl lesson 5 [--minari-path DIR] [--dataset ID]`. The data, in order: `--dataset`; the
# tutorial's `D4RL/pen/human-v2` (downloaded when online); in the local Minari folder `dapg/pen/mixed-v0`,
# then `dapg/pen/expert-25ep-v0`; with none of these, the lesson builds `dapg/pen/mixed-v0` (and the expert
# set) from the DAPG expert's weights, which ship with the package, into a cache folder, once (about 15 s; the
# command `offline-rl dataset build-pen --out DIR` builds all four local sets). Sections 1-4 and 6 run on that
# data (printed in section 1); sections 5 and 7 read records made on the local stand-ins above, whatever data
# this run trains on. Data folders: a folder of Minari datasets (`--minari-path DIR` or MINARI_DATASETS_PATH);
# online, `minari download D4RL/pen/human-v2` fetches the tutorial's.
#
# Budget. One IQL run of the tutorial's protocol (50,000 iterations, 50 evaluations) on one CPU core takes
# longer than this whole lesson should (the record's `train_seconds` say how long each took), and the claim
# needs 3 seeds of each method. So the full lesson trains seed 0
# of BC and IQL here at a *shortened* protocol, 10,000 iterations and no evaluation during training (the
# bench's sweep protocol; `--steps 50000 --seeds 0 1 2` trains the whole table here at the tutorial's
# protocol instead), and reads one pen record, bench/results/pen_datasets.json (`--datasets-from FILE`; `none`
# reads nothing): the three-dataset table, the seeds and budgets not trained here, and the record's runs of the
# same commands, which it sets its own beside (read only when the record was made on this run's data). The
# beta/tau sweep comes from bench/results/pen_sweep.json. The lesson says which numbers it read.

# %%
import sys

from offline_rl import best_episodes, recorded_runs, runs
from offline_rl.algos.bc import BehavioralCloning
from offline_rl.algos.iql_continuous import IQLContinuousAgent, make_sampler
from offline_rl.algos.iql_losses import advantage_weights, expectile_loss
from offline_rl.course import LessonReport, lesson_args, lesson_options, pen, pen_lesson, show_source
from offline_rl.data import DatasetSpec
from offline_rl.networks import TanhNormalActor
from offline_rl.parallel import run_parallel
from offline_rl.pen_protocol import MIXED_ID

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
DATASET = None  # a Minari dataset id (None: the order in the introduction); `--dataset ID` sets it too
MINARI_PATH = None  # a folder of local Minari datasets; `--minari-path DIR` sets it too
ARGS = ""  # any other option, as on the command line: e.g. "--preset corl --steps 50000 --workers 1" (all of them:
# offline-rl lesson 5 --help)
args = lesson_args(5, quick=QUICK, options=lesson_options.pen_options(DATASET, MINARI_PATH), first_cell=ARGS)
report = LessonReport(args)
opts = args.options
pen_lesson.headless_rendering()  # MUJOCO_GL=egl: no display needed
PROTOCOL, DT_PROTOCOL = pen_lesson.protocols(args.quick, opts.steps)  # full lesson: the bench's sweep protocol
SEEDS = opts.seeds or [args.seed]

# %% [markdown]
# ## 1. The data and the environment it was recorded in
# The dataset records its environment (`recover_environment`), *including the episode length*. That
# matters: Minari's D4RL pen datasets use 100-step episodes, while `gym.make("AdroitHandPen-v1")` gives
# gymnasium-robotics' 200. The tutorial evaluated on 200-step episodes (raw return 1872.69); the D4RL
# normalized score assumes 100. We evaluate in the dataset's environment and report the length used.
#
# No episode says which policy recorded it. What we can see is its return: we call the best quarter of
# the episodes by return "the best quarter" and the rest "the rest". On mixed-v0 these are mostly, not
# exactly, the expert's and the medium policy's episodes (an expert can drop the pen, the medium policy
# sometimes succeeds).

# %%
chosen = pen.choose_dataset(opts.dataset, opts.minari_path, args.quick, seed=args.seed, device=args.torch_device)
if chosen is None:
    print(pen.NO_DATA_MESSAGE, file=sys.stderr)
    raise SystemExit(2)
ds, dataset_id, minari_path, source = chosen
NOISE = dataset_id.startswith("tiny/")
spec = DatasetSpec.from_dataset(ds)
facts = best_episodes.dataset_facts(ds)
env = ds.recover_environment()
pen_lesson.print_data(dataset_id, source, facts, env)  # its size, its environment, its episodes' returns

# %% tags=["harness"]
pen_lesson.report_data(report, dataset_id, source, env, spec, ds, facts, PROTOCOL)
env.close()

# %% [markdown]
# ## 2. The replay buffer
# The dataset is a table of float32 tensors (the tutorial's `DoubleToFloat`). Batches of 256 are drawn
# *without replacement*: a stream of random permutations, so every transition is used once per epoch.
# `runs.build` makes the agent and this sampler as `offline-rl train iql` does: seeded, the agent, then the
# algorithm's `make_sampler`.

# %%
show_source(make_sampler)
iql_over = pen_lesson.iql_overrides(opts.preset, PROTOCOL)  # corl: its schedule spans the run's steps
small = {} if len(ds) >= 256 else {"batch_size": 32}  # tiny data (the tests'): batches that fit in one epoch
agent, sampler = runs.build("iql", ds, args.seed, opts.preset, {**iql_over, **small}, device=args.torch_device)
print({k: tuple(getattr(sampler.sample(), k).shape) for k in ("observations", "actions", "rewards")})

# %% tags=["harness"]
sampler = pen_lesson.report_sampler(report, ds, sampler)

# %% [markdown]
# ## 3. The losses, as the code runs them
# Lesson 3's losses, with two critics $Q_1, Q_2$ (the smaller of their targets $\bar Q_i$ is used), the
# expectile loss $L_2^\tau(u) = |\tau - \mathbb{1}(u < 0)|\,u^2$ at $\tau = 0.7$ and $\beta = 3$:
#
# $$L_V = \mathbb{E}\big[L_2^\tau\big(\min_i \bar Q_i(s, a) - V(s)\big)\big]$$
#
# $$L_Q = \mathbb{E}\Big[\sum_i \big(r + \gamma\,(1 - d)\,V(s') - Q_i(s, a)\big)^2\Big]$$
#
# $$L_\pi = -\mathbb{E}\big[\min\big(e^{\beta A(s,a)}, 100\big) \log \pi(a \mid s)\big], \qquad
# A(s, a) = \min_i \bar Q_i(s, a) - V(s)$$
#
# $$L_{BC} = -\mathbb{E}\big[\log \pi(a \mid s)\big] \qquad \text{(the control: every weight 1)}$$
#
# The actor is a tanh-Normal: u ~ N(mu(s), sigma(s)) with sigma >= 0.1, a = tanh(u); its log-probability
# subtracts log(1 - tanh(u)^2) (the change of variables). Both act with tanh(mu(s)) at evaluation. BC is
# IQL's actor loss with every weight set to 1: the only difference between the two policies is which
# transitions they weigh.

# %%
show_source(IQLContinuousAgent.losses, expectile_loss, advantage_weights, TanhNormalActor.log_prob,
            BehavioralCloning.losses)
print(agent.config)
pen_lesson.print_losses(agent.losses(sampler.sample()))

# %% [markdown]
# ## 4. BC and IQL, trained side by side
# Each run is exactly `offline-rl train ALGO --dataset D --preset P --steps N --eval-every 1000
# --eval-episodes 20 --final-episodes 100 --seed S` (`offline_rl.recorded_runs.train_run` calls
# `offline_rl.runs.train_run`, as the command does; the full lesson: N = 10,000 and `--eval-every 0`; the
# tutorial's protocol with `--steps 50000`), the
# runs spread over the cores with `offline_rl.parallel.run_parallel`, one torch thread each. The shared loop
# logs the metrics once every 100 steps, evaluates several environments stepped together with one batched
# policy call, and ends with 100 episodes. Finished runs in OUT/runs are reused (`--fresh` retrains).

# %%
common = dict(dataset=dataset_id, minari_path=minari_path, device=args.device, reuse=not opts.fresh, **PROTOCOL)
jobs = pen_lesson.train_jobs(SEEDS, args.out / "runs", common, opts.preset, iql_over, opts.with_dt, DT_PROTOCOL)
rows_here = run_parallel(recorded_runs.train_run, jobs, workers=1 if args.quick else opts.workers, desc="pen runs")
iql_dir, iql_summary, bc_summaries = pen_lesson.report_runs(report, rows_here)

# %% [markdown]
# ### Why IQL's losses climb, from 10^2 towards 10^4 over the tutorial's 50,000 iterations (not divergence)
# Q starts near 0 and learns the *discounted return*, which on the pen is in the thousands: rewards reach
# +50 a step when the pen is held at its goal, and pen episodes are truncated at 100 steps, not terminated,
# so `r + gamma V(s')` keeps bootstrapping past the time limit. While Q and V grow towards that scale,
# their squared errors grow with its square: an error of 5% on a value of 2,000 is a squared error of
# 10^4. Compare `q_mean` with the data's own discounted returns, and read the error *relative* to the
# value, sqrt(L_Q / 2) / q_mean: if that falls while L_Q climbs, the critic is getting better, not worse.

# %%
refs = pen.value_references(ds, agent.config.gamma)
curves_png = pen_lesson.plot_curves(args.out / "iql_pen_curves.png", refs, iql_summary, bc_summaries, facts, spec,
                                    PROTOCOL, agent.config.n_critics)
report.figure(curves_png, "Q and V climbing to the dashed and dotted lines of the data's returns (top right) while "
                          "the relative TD error falls (bottom left): growing losses, a better critic")

# %% tags=["harness"]
q_end = pen_lesson.report_curves(report, iql_summary["curves"], refs, PROTOCOL, agent.config.n_critics, args.quick)

# %% [markdown]
# ## 5. Three datasets, one question
# One seed says little here: the pen either reaches its goal orientation (about +50 a step) or drops, so
# the 100 final episodes of one policy spread over thousands, and the policies of two seeds differ. First, the
# table over seeds on mixed-v0, read from the one pen record (`bench/results/pen_datasets.json`, made by
# `python bench/bench_pen_datasets.py`, whose `--extend` added the runs below that are not at its own budgets):
# BC, %BC and IQL at the tutorial's 50,000 iterations, and the Decision Transformer at both of its budgets, 700
# steps (the budget its held-out loss chose) and 3000. Then this lesson's own runs beside the record's runs of the
# same commands (its seed 0 of BC and IQL at 10,000 iterations, added to the record with `--extend`), each with
# the command and versions that made the record's run.
#
# The same command with the same versions on the same kind of CPU gives the same numbers, and the record shows it:
# its BC and IQL seed 0 at 10,000 iterations were trained on the machine kind of the recorded full run (an AMD
# EPYC with AVX-512, MuJoCo 4.2.0), and that run of 2026-12-25 reproduced both to the last digit (IQL 43.0, BC
# 18.9; `reproduces_record_*: true`). Across CPU kinds that need not hold: AVX2 and AVX-512 kernels round
# differently, and the pen's contacts turn a difference in the last bits into other episodes. An earlier
# record of these commands (made under an older build of the package, on another machine, under MuJoCo 4.0.1;
# retired, so that one mixed-v0 record remains) had IQL 41.1 and BC 10.6: between builds and machines a seed's
# score moved by about one seed spread, and the run prints which versions differ.

# %%
datasets_record = pen_lesson.read_datasets_record(report, opts.datasets_record, args.quick or NOISE)
record = pen_lesson.read_bench_record(report, datasets_record, dataset_id, facts)  # its runs on this run's data
table, TABLE_PROTOCOL = pen_lesson.score_table(report, rows_here, record, (datasets_record or {}).get("file"),
                                               PROTOCOL, DT_PROTOCOL, opts.preset, iql_over)
pen_lesson.compare_with_record(report, rows_here, record)  # the runs here beside the record's same runs
lo = pen_lesson.data_levels(facts)

# %% tags=["harness"]
pen_lesson.report_scores(report, table, lo, dataset_id, minari_path, NOISE)
QUICK_NOTE = pen_lesson.quick_note(NOISE, spec, PROTOCOL)
pen_lesson.warn_quick(args.quick, QUICK_NOTE)

# %% [markdown]
# Now the question itself, on all three datasets: BC, %BC (the best quarter of the episodes), IQL, each at the
# tutorial's protocol with one set of hyper-parameters on every dataset (the tutorial's presets), and the
# Decision Transformer (preset `small`, asked for the best return in its data) at the budget where its loss
# on held-out episodes was lowest (a fifth of each dataset's episodes held out, `offline-rl train dt
# --holdout 0.2`; the record names the step). Three seeds of each; seed S evaluates every method on the same
# 100 episodes. "A beats B" means the one-std bands over seeds do not overlap,
# $\bar R_A - \sigma_A > \bar R_B + \sigma_B$. A claim that A does *not* beat B needs more than an absence of
# evidence: it holds only when even the edge of the bands leaves A less than 10 normalized points ahead,
# $\bar R_A - \bar R_B + \sigma_A + \sigma_B < 10$, and fails when A beats B. In between the spread is too
# wide for either answer, and the claim says **not resolved** with the smallest gap its 3 seeds could have
# detected, $\sigma_A + \sigma_B$ (often 15-20 points here). These are also two controllers (one expert, one
# perturbed copy of it): other bad controllers may mix differently; and %BC keeps few episodes, so its score
# moves with the seed and the machine (on another CPU, seed 0 of switch-v0 gave %BC 37.2 against the record's
# 59.0 ± 9.3). The numbers come from
# `python bench/bench_pen_datasets.py --minari-path DIR` (bench/results/pen_datasets.json; the lesson reads it).

# %%
pen_lesson.print_datasets_table(datasets_record)

# %% [markdown]
# What the course's record says (the claims below print the numbers, from whatever record this run read):
# on the **expert** data IQL and the DT are within a few points of BC, but the spreads (up to 19 points) are too
# wide to say that no method beats BC by 10 points: not resolved; %BC, left with 6 of the 25 episodes, falls far
# below; the DT beats %BC, so "the DT does not beat %BC" fails there. On **mixed-v0** %BC beats BC by a wide
# margin; IQL recovers part of that gap over BC and stays below %BC (that it does not beat %BC by 10 points
# holds). The DT's comparators there are named in `pen_lesson.PREDICTIONS`: %BC, the other filter, and IQL, the
# value-based method (the DT-against-IQL claim was added with the 3000-step runs, after the 700-step numbers
# were recorded). The DT beats IQL beyond the spread at both budgets (63.9 ± 6.8 after 700 steps, 82.4 ± 8.3
# after 3000, against 41.7 ± 5.5). Against %BC (58.8 ± 11.0) the budget decides: after 700 steps whether the DT
# leads by 10 points is not resolved (the test could detect only a gap above 17.8), after 3000 it is above %BC
# beyond the spread, so "the DT does not beat %BC by 10 points" fails there. The budget its held-out loss chose
# (700 steps, the median over the three sets) is not the one that scores best on mixed-v0: a lower held-out
# action loss is not a higher return. On **switch-v0** the prediction that IQL beats %BC is not resolved:
# IQL's mean is 4-5 points above BC's and %BC's, inside a spread of 18 points; nor is whether the DT leads %BC
# by 10, and the only difference beyond the spread is the DT above BC. Why the DT does well there is not
# measured here.

# %% tags=["harness"]
pen_lesson.report_datasets(report, datasets_record)
if datasets_record:
    report.figure(pen_lesson.plot_datasets(args.out / "pen_scores.png", datasets_record),
                  "in each panel, which bars' dots sit apart from the others' (only those differences are beyond the "
                  "seed spread), and where the bars stand against the dotted data's mean and the dashed best quarter")

# %% [markdown]
# ## 6. What the advantage weights do with good and bad episodes
# The actor copies each transition with weight $w = \min(e^{\beta A}, 100)$, $A = \min_i \bar Q_i(s, a) - V(s)$.
# With tau = 0.7, V sits above the average of Q over the data's actions, so most actions get A < 0 and a
# weight near 0, and the better ones A > 0, up to the clip at 100. BC is the same loss with every weight 1.
# Here, the trained IQL's weights (its first seed) on every transition of the data, for the best quarter
# of the episodes against the rest.
#
# beta is *not* scale-free. The pen's rewards are not rescaled (IQL rescales locomotion rewards, not
# Adroit's), so Q grows to the thousands and the advantages spread over tens: at the tutorial's beta = 3 the
# weight is a switch, 100 for A > log(100)/3 = 1.5 and ~0 below. Because beta only enters the actor's loss,
# one trained critic shows what every beta would do with it (third panel): only beta well below 1 grades
# the weights, and from beta 1 up they approach the same filter. How close beta 1, 3 and 10 come depends
# on the spread of A, which grows with training: the claim below tests it on this run's critic. It held on
# the critic after the tutorial's 50,000 iterations and fails after the full lesson's 10,000 (a smaller
# spread of A, so beta 1 still grades some weights): the printed clipped fractions say by how much.

# %%
iql_agent, _ = recorded_runs.load_agent(iql_dir)
aw = best_episodes.advantage_weights_on_data(iql_agent, ds)
wts = pen_lesson.weights_on_data(report, ds, aw, iql_agent.config, q_end)  # best quarter vs the rest, every beta
weights_png = pen_lesson.plot_weights(args.out / "advantage_weights.png", ds, wts)
report.figure(weights_png, "the orange (best-quarter) weights sitting right of the blue ones in the middle panel, "
                           "and on the right how the best quarter's share of the weight grows with beta past its "
                           "dotted share of the data")

# %% tags=["harness"]
pen_lesson.report_weights(report, wts, args.quick, NOISE)

# %% [markdown]
# ## 7. The two knobs: the inverse temperature beta and the expectile tau
# beta -> 0 makes every weight 1: BC. A large beta copies only the actions with the largest advantage. A
# larger tau pushes V up towards the best action seen in each state, so fewer actions count as better
# than V. The bench trains beta 0.5 (the IQL paper's Adroit value; its config also has actor dropout 0.1,
# left out here to change one thing at a time), 3 (the tutorial's) and 10 against tau 0.7 (the tutorial's and
# the paper's) and 0.9, 3 seeds a cell at the tutorial's 50,000 iterations, on `dapg/pen/mixed-v0`
# (`python bench/bench_pen_sweep.py`, bench/results/pen_sweep.json, about 20 minutes a cell on one core; the
# lesson reads whatever cells it holds). Within one tau and one seed the runs share their critic exactly (beta
# only enters L_pi, and the seed fixes the batches), so their differences are beta's. The claims say which
# differences are beyond the seed spread. In the course's record beta changes little at either tau (at tau
# 0.7 the mean falls from 45.6 to 39.9 between beta 0.5 and 10, inside spreads of 3-14 points), tau 0.9 ends
# above 0.7 at every beta (beyond the spread at beta 0.5 only), and no cell beats the tutorial's beyond the
# spread. That is not evidence that none is 10 points better: the tutorial's cell has a spread of 14 points, so
# the test could detect only gaps above 16-30 points, and "no cell beats the tutorial's by 10 points" is not
# resolved (tau 0.9 is 10-18 points above it in mean at every beta). The earlier one-seed sweep at 10,000
# iterations had ranked tau 0.9 below 0.7, a ranking its spread could not carry.

# %%
grid, sweep_rec = pen_lesson.read_sweep(report, opts.sweep_record, args.quick or NOISE)
if grid:
    mixed_levels = (datasets_record or {}).get("summary", {}).get(MIXED_ID)
    report.figure(pen_lesson.plot_sweep(args.out / "beta_tau_sweep.png", grid, sweep_rec, mixed_levels, lo, wts.split),
                  "whether any (beta, tau) point's seeds sit apart from the others' on the left (the dashed BC and "
                  "dash-dotted %BC lines at the same budget), and on the right whether more weight on the best "
                  "quarter goes with a higher score")
    pen_lesson.report_sweep_claims(report, grid, sweep_rec)  # which cells differ; beta only moves the actor

# %% [markdown]
# ## 8. The final score on the field's scale, and one rendered episode
# The D4RL normalized score of a return $R$ is
#
# $$\text{score} = 100\cdot\frac{R - R_{\text{random}}}{R_{\text{expert}} - R_{\text{random}}}$$
#
# with D4RL's pen references ($R_{\text{random}} = 96.26$ and $R_{\text{expert}} = 3076.83$, per 100-step
# episode). The tutorial's 1872.69 is a *raw* return over 200-step episodes on
# pen-human: not comparable to a 100-step return on other data; we print our raw return beside it, with
# the episode length.
#
# > **Where the tutorial misleads.** (1) Its 1872.69 comes from `gym.make("AdroitHandPen-v1")`, 200-step
# > episodes: put through the 100-step normalization it reads like a score it is not (printed below).
# > (2) It sets beta = 3 (as TorchRL's IQL does) and suggests tuning beta and tau, without values; an earlier
# > version of this lesson said it advised tuning beta among 1, 3 and 10, which it does not, and said that those three
# > weigh the data alike, which its own claim (section 6) reports false after 10,000 iterations (29-36% of
# > the weights clipped). The IQL paper's own Adroit setting is beta 0.5 with actor dropout 0.1; section 7
# > measures what beta and tau change at the full budget.
# > (3) Read alone, its loss curve (L_Q rising for the whole run) looks like divergence; section 4 shows it
# > is the value scale.

# %% tags=["harness"]
pen_lesson.print_final_score(iql_summary, spec, QUICK_NOTE if args.quick else None)
pen_lesson.report_final(report, iql_summary, iql_agent.policy(), spec, PROTOCOL, table, dataset_id)

# %%
try:
    video, ret, n = pen_lesson.render_episode(iql_agent.policy(), spec, args.out, seed=args.seed, quick=args.quick)
    report.figure(video, "whether the hand turns the pen to the goal orientation and holds it there, or drops it")
    pen_lesson.report_rendered_episode(report, iql_agent.policy(), spec, ret, n, seed=args.seed)
except (RuntimeError, ValueError) as e:  # no OpenGL (or no MP4 writer) here: say so, do not fail
    print(f"no video: {e}")
    report.add("video_error", str(e))

# %% [markdown]
# ## Take-away: which method when, and back to lesson 3
# From the three-dataset record, as the recorded full run of 2026-12-25 read it
# (bench/results/lesson5_full_summary.json; 3 seeds; "ties" = inside the seed spread):
#
# | the data's quality | what to use | what the record shows |
# |---|---|---|
# | expert throughout | BC | BC, IQL, DT tie; %BC drops 3/4 of good data |
# | varies *between* episodes | filter: %BC or the DT | far above BC, IQL between; DT > IQL (both budgets), %BC (3000) |
# | varies *within* episodes | no winner resolved | all within the spread, but the DT above BC |
#
# So the course's answer to "when does offline RL beat imitation?" on these pen sets is: not where the
# return can find the good episodes (filter instead), and not resolvably where it cannot, at this budget and
# these seeds. Two controllers made this data (an expert and one perturbed copy of it); other bad controllers
# may mix differently, and the published pen-cloned numbers (IQL 83 against BC 52 and 10%BC 47 in CORL, at 1M
# steps) are a case where IQL does win.
#
# Lesson 3 ran the same three losses on CartPole. What changed for the pen:
# - **the policy**: CartPole's categorical actor (a softmax over 2 actions, log pi(a|s) read off a table)
#   became a tanh-Normal over 24 joints: a Gaussian squashed into (-1, 1), whose log-likelihood needs the
#   change-of-variables term log(1 - tanh(u)^2), and which acts with its mode tanh(mu(s));
# - **the critics**: one Q became two, and V's target and the weights take their *minimum*, min_i Qtarget_i:
#   with 24-dimensional actions one network's error at some (s, a) is easily large, and the minimum of
#   two independent errors is a pessimistic, steadier estimate (the same trick as TD3/SAC);
# - **the expectile on mixed data**: in lesson 3, tau moved V from the mean of the data's returns towards
#   their maximum. Here that is the whole point: with tau = 0.7, V(s) sits above what the average action
#   achieves from s, so only actions better than that get weight, and the actor copies those, where BC,
#   weighting everything 1, copies the mixture (its Gaussian's mode lands between the expert's action and
#   the medium one, a worse action than either policy's). IQL only sees the data's actions, so it can never
#   be better than the *best* of them; how close it gets depends on how well Q(s, a) ranks two actions in
#   the same state. Section 6 measured that ranking (the weight on the best quarter), section 5 what it buys
#   against BC, %BC and the DT, section 7 what beta and tau change; the claims say what held.
# - **one new trap**: beta is not scale-free. On CartPole (rewards 1, Q <= 100) the advantages are small
#   numbers; on the pen's raw rewards they spread over tens, so from beta 1 up the weights are close to a
#   switch at A = log(100)/beta (section 6 measures how close). Scale the rewards, or choose beta from the
#   spread of A, before tuning it.
#
# Every choice in this lesson (BC or IQL, which beta and tau, which dataset's method) was made from online
# returns: rolling the policy out in the simulator, 20 or 100 episodes at a time. That is a simulator luxury,
# as the tutorial's own evaluation loop is: a hospital's or a robot's log comes without one. Lesson 7 measures
# how well the same choices can be made from the log alone, and on the pen with which regret.

# %% tags=["harness"]
report.save()
