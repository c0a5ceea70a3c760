"""Training steps per second: our discrete CQL against d3rlpy 2.8.1's DiscreteCQL on the same data.

Both train a Q-network with two hidden layers of 256 ReLU units, batch 256, Adam lr 3e-4, alpha 1, on
the same CartPole dataset (the collector's mixed behaviour policy), on the same device and number of
threads. d3rlpy pins gymnasium 1.0, so it lives in its own virtual environment; this script saves the
dataset to an .npz and runs the d3rlpy half as a subprocess with that environment's python:

    python bench/bench_cql.py --d3rlpy-python .venv-d3rlpy/bin/python      # writes bench/results/cql.json

What is timed:
- ours: the agent and sampler `offline_rl.runs.build` makes, trained by the shared training loop `runs.fit`
  (sampling, train_step, metric logging every 100 steps) -- what `offline-rl train cql` runs -- and, for
  reference, a bare `train_step` loop;
- d3rlpy: a bare loop `algo.update(dataset.sample_transition_batch(256))` (its cheapest path, no
  logging) and `algo.fit(...)` with a no-op logger (what a user runs).
The ratio reported is ours (shared loop) over d3rlpy's bare update loop: the comparison least
favourable to us. d3rlpy's DiscreteCQL is built on Double DQN (one more forward pass of the online
network on s') with a Huber TD loss and a hard target update every 8000 steps; that is its algorithm,
and we time it as shipped.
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

HERE = Path(__file__).resolve().parent


def d3rlpy_worker(npz: str, steps: int, batch: int, threads: int, device: str) -> dict:
    """Runs inside the d3rlpy environment: time DiscreteCQL updates on the saved arrays."""
    import torch

    torch.set_num_threads(threads)
    import d3rlpy

    d = np.load(npz)
    dataset = d3rlpy.dataset.MDPDataset(observations=d["observations"], actions=d["actions"][:, None],
                                        rewards=d["rewards"], terminals=d["terminations"],
                                        timeouts=d["truncations"], action_space=d3rlpy.ActionSpace.DISCRETE,
                                        action_size=int(d["n_actions"]))
    dev = "cuda:0" if device.startswith("cuda") else "cpu:0"

    def make():
        cfg = d3rlpy.algos.DiscreteCQLConfig(
            batch_size=batch, learning_rate=3e-4, alpha=1.0, gamma=0.99,
            encoder_factory=d3rlpy.models.VectorEncoderFactory(hidden_units=[256, 256]))
        algo = cfg.create(device=dev)
        algo.build_with_dataset(dataset)
        return algo

    def sync():
        if dev.startswith("cuda"):
            torch.cuda.synchronize()

    algo = make()
    for _ in range(20):  # warm-up: allocator, first kernels
        algo.update(dataset.sample_transition_batch(batch))
    sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        algo.update(dataset.sample_transition_batch(batch))
    sync()
    update_sps = steps / (time.perf_counter() - t0)

    algo = make()
    t0 = time.perf_counter()
    algo.fit(dataset, n_steps=steps, n_steps_per_epoch=steps, show_progress=False, save_interval=10**9,
             logger_adapter=d3rlpy.logging.NoopAdapterFactory())
    sync()
    fit_sps = steps / (time.perf_counter() - t0)
    return {"d3rlpy_version": d3rlpy.__version__, "torch": torch.__version__, "update_loop_steps_per_s": update_sps,
            "fit_steps_per_s": fit_sps, "threads": torch.get_num_threads()}


def ours(ds, steps: int, batch: int, device: str) -> dict:
    import torch

    from offline_rl.loop_config import LoopConfig
    from offline_rl.runs import build, fit
    from offline_rl.updaters import make_updater

    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    # d3rlpy's settings, seed 0 (build seeds everything, then makes the agent and its epoch sampler)
    settings = {"batch_size": batch, "hidden": (256, 256), "lr": 3e-4, "cql_alpha": 1.0}
    agent, sampler = build("cql", ds, 0, overrides=settings, device=device)
    for _ in range(20):
        agent.train_step(sampler.sample())
    sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        m = agent.train_step(sampler.sample())
    float(m["loss"])  # one read-back, as the shared loop does per log window
    sync()
    bare = steps / (time.perf_counter() - t0)

    agent, sampler = build("cql", ds, 0, overrides=settings, device=device)
    loop_config = LoopConfig(steps=steps, log_every=100, eval_every=0, final_episodes=0, checkpoint_every=0)
    t0 = time.perf_counter()
    fit(*make_updater([agent], [sampler]), loop_config, seeds=[0], progress=False)
    sync()
    loop = steps / (time.perf_counter() - t0)
    return {"shared_loop_steps_per_s": loop, "bare_train_step_steps_per_s": bare, "threads": torch.get_num_threads(),
            "torch": torch.__version__}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--d3rlpy-python", default=None,
                   help="python of the venv with d3rlpy 2.8.1 (e.g. .venv-d3rlpy/bin/python); omit to time ours only")
    p.add_argument("--steps", type=int, default=1000, help="timed steps per measurement")
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds; medians are reported")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--episodes", type=int, default=100, help="CartPole episodes in the dataset")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads, the same for both")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default=str(HERE / "results" / "cql.json"))
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)  # internal: the d3rlpy subprocess
    a = p.parse_args(argv)

    if a.worker:
        print(json.dumps(d3rlpy_worker(a.worker, a.steps, a.batch, a.threads, a.device)))
        return 0

    os.environ["OFFLINE_RL_THREADS"] = str(a.threads)
    from offline_rl.collect import collect_dataset
    from offline_rl.utils import configure_threads, get_device, versions, write_record

    configure_threads(a.threads)
    device = str(get_device(a.device))
    ds = collect_dataset("CartPole-v1", episodes=a.episodes, seed=0, device=device)
    result = {"dataset": {"env": "CartPole-v1", "episodes": ds.n_episodes, "transitions": len(ds),
                          "behaviour": "mixed, 70% random"},
              "network": [256, 256], "batch": a.batch, "steps": a.steps, "device": device, "threads": a.threads,
              "command": " ".join([Path(sys.executable).name, *sys.argv]), "versions": versions()}
    print(f"dataset: {len(ds)} transitions; {a.rounds} rounds of {a.steps} timed steps each at batch {a.batch} "
          f"on {device}, {a.threads} thread(s); ours and d3rlpy alternate, so both see the same machine load")
    npz = None
    tmp = tempfile.TemporaryDirectory()
    if a.d3rlpy_python:
        npz = Path(tmp.name) / "cartpole.npz"
        cpu = ds.to("cpu")
        np.savez(npz, observations=cpu.observations.numpy(), actions=cpu.actions.numpy(),
                 rewards=cpu.rewards.numpy(), terminations=cpu.terminations.numpy(),
                 truncations=cpu.truncations.numpy(), n_actions=np.int64(ds.n_actions))
    rounds = []
    for i in range(a.rounds):
        row = {"ours": ours(ds, a.steps, a.batch, device)}
        msg = (f"round {i + 1}: ours {row['ours']['shared_loop_steps_per_s']:.0f} steps/s (shared loop), "
               f"{row['ours']['bare_train_step_steps_per_s']:.0f} (bare train_step)")
        if npz is not None:
            cmd = [a.d3rlpy_python, str(Path(__file__).resolve()), "--worker", str(npz), "--steps", str(a.steps),
                   "--batch", str(a.batch), "--threads", str(a.threads), "--device", device]
            env = {**os.environ, "OMP_NUM_THREADS": str(a.threads), "MKL_NUM_THREADS": str(a.threads)}
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
            if proc.returncode != 0:
                sys.stderr.write(proc.stderr[-3000:])
                raise SystemExit(f"the d3rlpy subprocess failed (exit {proc.returncode}); is d3rlpy 2.8.1 "
                                 f"installed for {a.d3rlpy_python}? See bench/README.md")
            row["d3rlpy"] = json.loads(proc.stdout.strip().splitlines()[-1])
            msg += (f"; d3rlpy {row['d3rlpy']['update_loop_steps_per_s']:.0f} (bare update loop), "
                    f"{row['d3rlpy']['fit_steps_per_s']:.0f} (fit)")
        print(msg, flush=True)
        rounds.append(row)
    tmp.cleanup()
    result["rounds"] = rounds
    med = lambda side, key: float(np.median([r[side][key] for r in rounds]))  # noqa: E731
    result["ours"] = {"shared_loop_steps_per_s": med("ours", "shared_loop_steps_per_s"),
                      "bare_train_step_steps_per_s": med("ours", "bare_train_step_steps_per_s")}
    print(f"ours (median):   {result['ours']['shared_loop_steps_per_s']:.0f} steps/s (shared loop), "
          f"{result['ours']['bare_train_step_steps_per_s']:.0f} steps/s (bare train_step)")
    if npz is not None:
        d = result["d3rlpy"] = {"update_loop_steps_per_s": med("d3rlpy", "update_loop_steps_per_s"),
                                "fit_steps_per_s": med("d3rlpy", "fit_steps_per_s"),
                                "version": rounds[0]["d3rlpy"]["d3rlpy_version"]}
        ours_sps = result["ours"]["shared_loop_steps_per_s"]
        result["ratio_ours_over_d3rlpy"] = ours_sps / d["update_loop_steps_per_s"]
        result["ratio_ours_over_d3rlpy_fit"] = ours_sps / d["fit_steps_per_s"]
        result["ratio_per_round"] = [r["ours"]["shared_loop_steps_per_s"] / r["d3rlpy"]["update_loop_steps_per_s"]
                                     for r in rounds]
        print(f"d3rlpy (median): {d['update_loop_steps_per_s']:.0f} steps/s (bare update loop), "
              f"{d['fit_steps_per_s']:.0f} steps/s (fit)")
        print(f"ratio: {result['ratio_ours_over_d3rlpy']:.2f}x against d3rlpy's bare update loop, "
              f"{result['ratio_ours_over_d3rlpy_fit']:.2f}x against its fit() (per round: "
              f"{', '.join(f'{x:.2f}' for x in result['ratio_per_round'])})")
    write_record(a.out, result)
    print(f"written to {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
