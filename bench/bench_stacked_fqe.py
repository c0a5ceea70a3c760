"""FQE of K policies: `fit_fqe_stacked` (K stacked copies, one step for all) against K sequential `fit_fqe` calls.

Lesson 7 fits FQE for ~25 candidate policies on each CartPole log. This script fits K = 25 distinct CartPole
policies (the log's heuristic at 5 gains mixed with uniform actions at 5 random fractions) on one CartPole log of
the lesson's size, with FQE's default network and batch, both ways, on one thread, and records the seconds (wall
and CPU) each way, their ratio, and the largest difference between the two ways' estimates (round-off: they must
agree), with the 1-minute load average before and after each way, in interleaved rounds; the ratio is of each way's
best round.

    OFFLINE_RL_THREADS=1 python bench/bench_stacked_fqe.py      # about 3 minutes on an idle core
Writes bench/results/stacked_fqe.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RANDOM_FRACTIONS = (0.1, 0.3, 0.5, 0.7, 0.9)
GAINS = (0.25, 0.5, 1.0, 2.0, 4.0)


def candidate_policies(k: int) -> list:
    """K distinct CartPole policies like the log's behaviour (so FQE stays on the log's support): with
    probability 1 - eps the heuristic "push where the pole falls", a = [theta + c theta_dot > 0], else a uniform
    action, pi(. | s) = (1 - eps) onehot(a) + eps / 2, for 5 random fractions eps x 5 gains c (then repeated
    with c shifted by 0.1 when K > 25)."""
    import torch

    from offline_rl.ope import DiscretePolicy, greedy_probs

    policies = []
    for i in range(k):
        eps = RANDOM_FRACTIONS[i % len(RANDOM_FRACTIONS)]
        gain = GAINS[(i // len(RANDOM_FRACTIONS)) % len(GAINS)] + 0.1 * (i // (len(RANDOM_FRACTIONS) * len(GAINS)))

        def probs(obs: torch.Tensor, eps: float = eps, gain: float = gain) -> torch.Tensor:
            return (1 - eps) * greedy_probs((obs[:, 2] + gain * obs[:, 3] > 0).long(), 2) + eps / 2

        policies.append(DiscretePolicy(probs, 2, f"heuristic c={gain:g}, random {eps:g}"))
    return policies


def timed(fn):
    """fn()'s result, its wall and CPU seconds, and the 1-minute load average before and after."""
    load_before = os.getloadavg()[0]
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return out, {"wall_seconds": wall, "cpu_seconds": cpu, "load_average_before": load_before,
                 "load_average_after": os.getloadavg()[0]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policies", type=int, default=25, help="K, the number of policies (default 25)")
    p.add_argument("--steps", type=int, default=2000, help="FQE steps per policy (default 2000)")
    p.add_argument("--episodes", type=int, default=100, help="episodes of the CartPole log (default 100)")
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds of both ways (default 2)")
    p.add_argument("--json", default=str(HERE / "results" / "stacked_fqe.json"))
    args = p.parse_args(argv)
    for name in ("policies", "steps", "episodes", "rounds"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be a whole number >= 1; got {getattr(args, name)}")

    import numpy as np
    import torch

    from offline_rl.course.cartpole import dataset
    from offline_rl.ope import FQEConfig, fit_fqe, fit_fqe_stacked
    from offline_rl.utils import configure_threads, versions, write_record

    configure_threads(1)
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    log = dataset(seed=0, episodes=args.episodes)
    policies = candidate_policies(args.policies)
    config = FQEConfig(steps=args.steps)
    fit_fqe_stacked(policies[:2], log, FQEConfig(steps=20, bootstrap=0), progress=False)  # warm up both paths
    fit_fqe(policies[0], log, FQEConfig(steps=20, bootstrap=0), progress=False)
    # Interleaved rounds (the order swapped every round): the other processes on the machine come and go, and
    # the least disturbed round of each way (its minimum) is the fairest comparison.
    times: dict[str, list[dict]] = {"stacked": [], "sequential": []}
    ways = {"stacked": lambda: fit_fqe_stacked(policies, log, config, progress=False),
            "sequential": lambda: [fit_fqe(pi, log, config, progress=False) for pi in policies]}
    results = {}
    for r in range(args.rounds):
        for way in (("stacked", "sequential") if r % 2 == 0 else ("sequential", "stacked")):
            results[way], seconds = timed(ways[way])
            times[way].append(seconds)
    stacked, sequential = results["stacked"], results["sequential"]
    best = {way: {kind: min(t[kind] for t in rounds) for kind in ("wall_seconds", "cpu_seconds")}
            for way, rounds in times.items()}
    values = np.array([[s.value, q.value] for s, q in zip(stacked, sequential)])
    # The gap per loss window (the largest over the K policies): it starts at float32 round-off (~1e-7) and grows
    # with the steps as training amplifies it (a batched matmul rounds differently from nn.Linear's), so the
    # values' gap at the end is amplified round-off, not a difference of the method.
    window_gaps = np.array([[abs(a - b) / abs(b) for (_, a), (_, b) in zip(s.td_loss_curve, q.td_loss_curve)]
                            for s, q in zip(stacked, sequential)]).max(0)
    shown_windows = sorted({*range(0, len(window_gaps), 5), len(window_gaps) - 1})  # every 5th, and the last
    initial_gap = max(float(np.abs(s.initial_values - q.initial_values).max()) for s, q in zip(stacked, sequential))
    record = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "started": started,
        "what": "FQE of K CartPole policies: fit_fqe_stacked against K sequential fit_fqe calls, one thread",
        "policies": args.policies, "steps": args.steps, "transitions": len(log), "episodes": log.n_episodes,
        "config": {"hidden": list(config.hidden), "batch_size": config.batch_size, "lr": config.lr,
                   "target_tau": config.target_tau, "gamma": config.gamma},
        "threads": torch.get_num_threads(),
        "rounds": args.rounds, "seconds_per_round": times, "best_round_seconds": best,
        "speedup_wall": best["sequential"]["wall_seconds"] / best["stacked"]["wall_seconds"],
        "speedup_cpu": best["sequential"]["cpu_seconds"] / best["stacked"]["cpu_seconds"],
        "max_abs_value_difference": float(np.abs(values[:, 0] - values[:, 1]).max()),
        "max_relative_value_difference": float((np.abs(values[:, 0] - values[:, 1]) / np.abs(values[:, 1])).max()),
        "max_abs_initial_value_difference": initial_gap,
        "max_relative_td_loss_gap_per_window": {int(sequential[0].td_loss_curve[i][0]): float(window_gaps[i])
                                                for i in shown_windows},
        "value_range": [float(values[:, 1].min()), float(values[:, 1].max())],
        "diverged": sum(e.diverged_at is not None for e in stacked),
        "versions": versions(),
    }
    write_record(args.json, record)
    print(f"K={args.policies}, {args.steps} steps, best of {args.rounds} rounds: stacked "
          f"{best['stacked']['wall_seconds']:.1f} s, sequential {best['sequential']['wall_seconds']:.1f} s "
          f"(x{record['speedup_wall']:.2f} wall, "
          f"x{record['speedup_cpu']:.2f} CPU); max |value difference| {record['max_abs_value_difference']:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
