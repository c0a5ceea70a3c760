"""The Adroit pen protocol: the datasets, budgets, sweeps and thresholds that lesson 5, lesson 6 and the pen
benchmarks (`bench/bench_iql_pen.py`, `bench_pen_datasets.py`, `bench_pen_sweep.py`, `bench_select_pen.py`)
share. Torch-free: constants only, so a script can read the protocol without loading the training stack
(`tests/test_pen_protocol.py` checks that importing this module loads no torch).

The runs themselves are trained and read back by `offline_rl.recorded_runs`; what a trained critic's weights do
on the data is `offline_rl.best_episodes`.
"""

from __future__ import annotations

HUMAN_ID = "D4RL/pen/human-v2"  # the reference tutorial's data (downloadable when online)
# The local stand-in sets (not public Minari datasets: the ids are ours), rebuilt by `offline_rl.pen_standins`
# (`offline-rl dataset build-pen`):
MIXED_ID = "dapg/pen/mixed-v0"                # 25 expert + 75 medium episodes, shuffled
EXPERT_ID = "dapg/pen/expert-25ep-v0"         # 25 expert episodes, the size of pen-human
EXPERT_250_ID = "dapg/pen/expert-250ep-v0"    # 250 expert episodes
SWITCH_ID = "dapg/pen/switch-v0"              # every episode alternates expert and medium segments

TUTORIAL_SCORE = 1872.69  # the tutorial's result: a raw return over 200-step episodes
# The tutorial's protocol: 50k iterations, 20 evaluation episodes every 1,000, 100 final episodes.
PROTOCOL: dict[str, int] = {"steps": 50_000, "eval_every": 1000, "eval_episodes": 20, "final_episodes": 100}
# The beta x expectile sweep (the reference tutorial's advice: tune these two), at a shorter budget. The
# pen's rewards are not rescaled, so Q reaches thousands and the advantages spread over tens (lesson 5 prints
# their std): beta 1, 3 and 10 all turn the weights into the same 0-or-100 switch. The sweep spans the regimes
# instead: beta 0.03 (graded weights, almost none clipped), 0.3 (about a quarter clipped), the tutorial's 3.
SWEEP_BETAS: tuple[float, ...] = (0.03, 0.3, 3.0)
SWEEP_EXPECTILES: tuple[float, ...] = (0.7, 0.9)
SWEEP_PROTOCOL: dict[str, int] = {"steps": 10_000, "eval_every": 0, "eval_episodes": 20, "final_episodes": 100}
# Betas at which lesson 5 re-weights the data with one trained critic (no training: beta only enters L_pi).
WEIGHT_BETAS: tuple[float, ...] = (0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
# The DT on the pen: preset small (embedding 64, 2 layers: a third of the default's cost), 700 steps: the median
# over the three pen sets of the step where its loss on held-out episodes was lowest (bench/bench_pen_datasets.py,
# bench/results/pen_datasets.json's dt_protocol; tests/test_lesson5.py checks that the two agree).
DT_PRESET, DT_STEPS = "small", 700
TOP_FRACTION = 0.25  # the "best quarter" of the episodes by return (mixed-v0: 25 of its 100 are the expert's)
# The smallest gap in normalized score a claim about two methods counts (lessons 5 and 6): "A does not beat B"
# holds only when the seed spreads rule out A leading by this much; otherwise the claim is not resolved.
SCORE_EFFECT = 10.0

__all__ = ["DT_PRESET", "DT_STEPS", "EXPERT_250_ID", "EXPERT_ID", "HUMAN_ID", "MIXED_ID", "PROTOCOL",
           "SCORE_EFFECT", "SWEEP_BETAS", "SWEEP_EXPECTILES", "SWEEP_PROTOCOL", "SWITCH_ID", "TOP_FRACTION",
           "TUTORIAL_SCORE", "WEIGHT_BETAS"]
