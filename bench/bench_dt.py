"""Training speed of our Decision Transformer against d3rlpy's, on the same CartPole data and sizes.

    python bench/bench_dt.py --d3rlpy-python /work/venv-d3rlpy/bin/python

Both train a DT with batch 64, context 20, embedding 128, 3 layers, 4 heads, dropout 0.1, on one CPU
thread (torch.set_num_threads(1) in both processes), on the same mixed-quality CartPole-v1 episodes
(saved to an .npz that the d3rlpy process reads). Each measures update steps per second *including its
own batch sampling* (ours: TrajectorySampler on the device; d3rlpy: `sample_trajectory_batch` +
`update`), after a warm-up. Writes bench/results/dt.json and prints the ratio.

d3rlpy 2.8.1 pins gymnasium 1.0.0, so it lives in its own environment (see bench/README.md); the
d3rlpy part runs as a subprocess with that environment's python (`--d3rlpy-worker`, internal).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIZES = {"batch_size": 64, "context": 20, "embed_dim": 128, "n_layers": 3, "n_heads": 4, "dropout": 0.1}
RANDOM_FRACTIONS = (1.0, 0.9, 0.7, 0.5, 0.3)


def make_data(path: Path, episodes_per_fraction: int, seed: int) -> dict:
    """Mixed-quality CartPole episodes as flat arrays (d3rlpy's MDPDataset layout) in an .npz."""
    from offline_rl.collect import collect

    obs, act, rew, term, trunc = [], [], [], [], []
    for i, f in enumerate(RANDOM_FRACTIONS):
        for ep in collect("CartPole-v1", episodes_per_fraction, random_fraction=f, seed=seed + i).episodes:
            obs.append(ep["observations"][:-1])
            act.append(ep["actions"])
            rew.append(ep["rewards"])
            term.append(ep["terminations"])
            trunc.append(ep["truncations"])
    arrays = {"observations": np.concatenate(obs).astype(np.float32), "actions": np.concatenate(act),
              "rewards": np.concatenate(rew).astype(np.float32), "terminals": np.concatenate(term),
              "timeouts": np.concatenate(trunc)}
    np.savez(path, **arrays)
    returns = np.array([r.sum() for r in rew])
    return {"transitions": int(len(arrays["rewards"])), "episodes": int(len(rew)),
            "return_min": float(returns.min()), "return_max": float(returns.max()),
            "return_mean": float(returns.mean())}


def bench_ours(npz: Path, warmup: int, steps: int, precision: str, device: str = "cpu") -> dict:
    import gymnasium as gym
    import torch

    from offline_rl.data import OfflineDataset
    from offline_rl.runs import build

    torch.set_num_threads(1)
    d = np.load(npz)
    env = gym.make("CartPole-v1")
    ds = OfflineDataset.from_arrays(d["observations"], d["actions"], d["rewards"], d["observations"],
                                    d["terminals"], d["timeouts"], observation_space=env.observation_space,
                                    action_space=env.action_space, device=device,
                                    metadata={"env_id": "CartPole-v1", "max_episode_steps": 500})
    agent, sampler = build("dt", ds, 0, overrides={"precision": precision, **SIZES})  # seeded 0, as `train dt`
    for _ in range(warmup):
        agent.train_step(sampler.sample())
    if torch.cuda.is_available() and device != "cpu":
        torch.cuda.synchronize()
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        m = agent.train_step(sampler.sample())
    float(m["loss_action"])  # the one sync
    secs, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"steps_per_s": steps / secs, "steps_per_cpu_s": steps / cpu, "seconds": secs, "cpu_seconds": cpu,
            "steps": steps, "precision": agent.precision,
            "n_params": sum(p.numel() for p in agent.model.parameters()),
            "config": {k: getattr(agent.config, k) for k in SIZES}}


def d3rlpy_worker(npz: Path, out: Path, warmup: int, steps: int) -> None:
    """Runs inside the d3rlpy environment."""
    import d3rlpy
    import torch

    torch.set_num_threads(1)
    d = np.load(npz)
    dataset = d3rlpy.dataset.MDPDataset(d["observations"], d["actions"].reshape(-1, 1), d["rewards"],
                                        d["terminals"], timeouts=d["timeouts"],
                                        action_space=d3rlpy.constants.ActionSpace.DISCRETE, action_size=2)
    cfg = d3rlpy.algos.DiscreteDecisionTransformerConfig(
        batch_size=SIZES["batch_size"], context_size=SIZES["context"], num_heads=SIZES["n_heads"],
        num_layers=SIZES["n_layers"], attn_dropout=SIZES["dropout"], resid_dropout=SIZES["dropout"],
        embed_dropout=SIZES["dropout"], max_timestep=500,
        # The embedding size is the state encoder's output: one 128-unit layer.
        encoder_factory=d3rlpy.models.VectorEncoderFactory(hidden_units=[SIZES["embed_dim"]]))
    algo = cfg.create(device="cpu:0")
    d3rlpy.algos.transformer.base.build_scalers_with_trajectory_slicer(algo, dataset)
    algo.create_impl(dataset.sample_transition().observation_signature.shape[0], 2)

    def step():
        batch = dataset.sample_trajectory_batch(SIZES["batch_size"], length=SIZES["context"])
        return algo.update(batch)

    for _ in range(warmup):
        step()
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        step()
    secs, cpu = time.perf_counter() - t0, time.process_time() - c0
    n_params = sum(p.numel() for p in algo.impl._modules.transformer.parameters())
    out.write_text(json.dumps({"steps_per_s": steps / secs, "steps_per_cpu_s": steps / cpu, "seconds": secs,
                               "cpu_seconds": cpu, "steps": steps,
                               "d3rlpy": d3rlpy.__version__, "torch": torch.__version__,
                               "n_params": n_params}))


PEN_COMMAND = ("offline-rl train dt --dataset dapg/pen/expert-25ep-v0 --minari-path ../shared/data/minari "
               "--steps 3000 --eval-every 0 --final-episodes 100 --checkpoint-every 1000 --out RUN_DIR")


def record_pen(run_dir: Path, out: Path) -> None:
    """The final normalized score of a DT run on the Adroit pen stand-in, next to what produced it."""
    from offline_rl.utils import read_json, write_record

    s = read_json(run_dir / "summary.json")
    keys = ("algo", "dataset", "seed", "device", "steps", "config", "train_steps_per_s", "train_seconds",
            "final_return_mean", "final_return_std", "final_normalized_score", "final_normalized_std",
            "final_episodes", "max_episode_steps", "versions")
    rec = {k: s.get(k) for k in keys}
    rec["command"] = PEN_COMMAND.replace("RUN_DIR", str(run_dir))
    rec["note"] = ("CPU, one torch thread, machine shared with other jobs (train_steps_per_s is noisy). "
                   "Reference: CORL's DT reached ~68 normalized on D4RL pen-human (a different, human dataset).")
    write_record(out, rec)
    print(f"normalized score {rec['final_normalized_score']:.1f} +- {rec['final_normalized_std']:.1f} over "
          f"{rec['final_episodes']} episodes; written {out}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--d3rlpy-python", default=None, help="python of the d3rlpy environment (omit to skip)")
    p.add_argument("--steps", type=int, default=60, help="timed update steps per implementation")
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--episodes-per-fraction", type=int, default=20)
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "dt.json"))
    p.add_argument("--record-pen", metavar="RUN_DIR", default=None,
                   help="instead: write bench/results/dt_pen.json from a finished `offline-rl train dt` run on pen")
    p.add_argument("--d3rlpy-worker", nargs=2, metavar=("NPZ", "OUT"), help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.d3rlpy_worker:
        d3rlpy_worker(Path(a.d3rlpy_worker[0]), Path(a.d3rlpy_worker[1]), a.warmup, a.steps)
        return
    os.environ.setdefault("OFFLINE_RL_THREADS", "1")
    from offline_rl.utils import versions, write_record

    if a.record_pen:
        record_pen(Path(a.record_pen), Path(__file__).parent / "results" / "dt_pen.json")
        return

    with tempfile.TemporaryDirectory() as tmp:
        npz = Path(tmp) / "cartpole_mixed.npz"
        data = make_data(npz, a.episodes_per_fraction, seed=0)
        print(f"data: {data}")
        result = {"benchmark": "Decision Transformer train steps/s, CartPole-v1 mixed data, CPU, 1 thread",
                  "sizes": SIZES, "data": data, "versions": versions(), "ours": {}}
        for precision in ("fp32", "auto"):
            r = bench_ours(npz, a.warmup, a.steps, precision)
            result["ours"][precision] = r
            print(f"ours ({r['precision']}): {r['steps_per_s']:.2f} steps/s")
        if a.d3rlpy_python:
            out = Path(tmp) / "d3rlpy.json"
            subprocess.run([a.d3rlpy_python, __file__, "--d3rlpy-worker", str(npz), str(out), "--steps",
                            str(a.steps), "--warmup", str(a.warmup)], check=True)
            r = json.loads(out.read_text())
            result["d3rlpy"] = r
            print(f"d3rlpy {r['d3rlpy']} DiscreteDecisionTransformer: {r['steps_per_s']:.2f} steps/s")
            for precision, ours in result["ours"].items():
                ratio = ours["steps_per_s"] / r["steps_per_s"]
                cpu_ratio = ours["steps_per_cpu_s"] / r["steps_per_cpu_s"]
                result[f"ratio_{precision}"] = ratio
                result[f"cpu_ratio_{precision}"] = cpu_ratio
                print(f"ratio ours({ours['precision']}) / d3rlpy = {ratio:.2f}x wall, {cpu_ratio:.2f}x per CPU-second "
                      f"({'meets' if min(ratio, cpu_ratio) >= 2 else 'BELOW'} the 2x target)")
    result["command"] = " ".join(["python", *sys.argv])
    write_record(a.out, result)
    print(f"written {a.out}")


if __name__ == "__main__":
    main()
