"""Training runs and their folders: what `offline-rl train` does, as functions a program calls.

    from offline_rl.runs import RunConfig, train_run, resume, load_run

    result = train_run(RunConfig("cql", "cartpole/mixed-v0", steps=3000, out="runs/cql"))
    result.summary["final_return_mean"]           # the run folder's summary.json
    resume("runs/cql", steps=6000)                 # go on from its checkpoint (identical to one longer run)
    agent, spec, run = load_run("runs/cql")        # the trained agent, e.g. for `offline_rl.evaluation`

`RunConfig` holds the options of one run (the fields `offline-rl train` takes, picklable: a sweep's jobs are
lists of them; the loop's own options are its `LoopConfig` fields, `config.loop`). `train_seeds(config, seeds)`
trains several seeds, stacked in one process where the algorithm allows (`offline_rl.updaters`), else one after
another. The command line (`offline_rl.cli`) only parses into these calls; lessons, `course/` and `sweep` call
them directly.

Beneath the folders, in memory: `build(algo, dataset, seed, preset, overrides)` makes one seed's agent and
sampler (from an `OfflineDataset` or a Minari id), and `fit(updater, sampler, loop, seeds=...)` trains them
(`updaters.make_updater` makes the updater: one agent, or K seeds stacked); `train_run` and `train_seeds` build
and fit every seed that way, then write its folder.

    agent, sampler = build("cql", dataset, seed=0)
    result = fit(*updaters.make_updater([agent], [sampler]), LoopConfig(steps=3000, eval_every=0), seeds=[0])[0]

A run folder holds:
- `run.json` (`run_record`): the algorithm, the run's options (`RUN_ARGS`), the device, the agent's config
  and the dataset's spec: what `resume`, `load_run` and `offline-rl evaluate` read;
- `checkpoint.pt` (every `checkpoint_every` steps and at the end), `metrics.csv` (a row per log window, as
  the run goes), `tb/` with `tensorboard`;
- `summary.json` (`summary_record`) and `training_curves.png`, when the run has finished.
A multi-seed run writes `DIR/seed_N/` run folders and `DIR/summary.json` (`seeds_summary`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np

from offline_rl import train_log
from offline_rl.loop_config import LoopConfig
from offline_rl.utils import (
    check_out_dir,
    configure_threads,
    get_device,
    prepare_out_dir,
    read_json,
    seed_everything,
    versions,
    write_json,
)

# `offline-rl --help` imports this module (through `sweep` and `arguments`, for RunConfig's defaults), so what
# imports torch (algos, data, training, checkpoints, stacked) or matplotlib (plotting) is imported inside the
# functions that train, load or plot: the help answers before torch (seconds) has loaded. (`train_log` is
# torch-free.)

# The options of a run that run.json records under "args" (and `resume` restores).
RUN_ARGS = ("dataset", "minari_path", "preset", "steps", "seed", "eval_every", "eval_episodes", "final_episodes",
            "checkpoint_every", "max_abs_q", "log_every", "batch", "holdout")


class RunSetupError(ValueError):
    """A run that cannot start as asked (unknown algorithm, an occupied folder, a resume that does not fit);
    raised before anything is written. `offline-rl train` reports it as a usage error (exit status 2)."""


@dataclass
class RunConfig(LoopConfig):
    """One training run: `offline-rl train ALGO --dataset DATASET ...`, field for option.

    The loop's options (`steps`, `log_every`, `eval_every`, `eval_episodes`, `final_episodes`, `checkpoint_every`,
    `max_abs_q`, `tensorboard`) are `LoopConfig`'s fields, declared and checked there (keyword-only);
    `config.loop` is that LoopConfig alone. `overrides` are config fields of the algorithm (`--set KEY=VALUE`,
    values already parsed), applied over the defaults and the `preset`; `batch` sets `batch_size` (an override of
    the same field wins).
    """

    algo: str
    dataset: str
    out: str | None = None             # the run folder (default runs/<algo>_<dataset>_seed<seed>)
    seed: int = 0
    preset: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    batch: int | None = None
    minari_path: str | None = None     # a folder of Minari datasets (default: MINARI_DATASETS_PATH)
    device: str | None = None          # default: cuda when available
    compile: bool = False              # torch.compile the training step (updaters.compile_agent)
    clip_actions: bool = False         # clip dataset actions into the action space
    overwrite: bool = False            # replace an earlier run in `out`
    holdout: float = 0.0               # hold out this share of the episodes (seeded by `seed`), train on the
    #                                    rest, log the agent's loss on them every log window (0: train on all)

    def __post_init__(self):
        super().__post_init__()  # the loop's numbers, each against its bounds
        for name in ("out", "minari_path"):  # paths are kept as text: run.json records them
            value = getattr(self, name)
            if value is not None and not isinstance(value, str):
                setattr(self, name, os.fspath(value))
        self.overrides = dict(self.overrides or {})

    def run_dir(self) -> Path:
        """The run folder: `out`, else runs/<algo>_<dataset>_seed<seed>."""
        return Path(self.out or Path("runs") / f"{self.algo}_{self.dataset.replace('/', '_')}_seed{self.seed}")

    def argv(self) -> list[str]:
        """The `offline-rl train` arguments of this run (what a user types to train the same thing)."""
        words = ["train", self.algo, "--dataset", self.dataset, "--steps", str(self.steps), "--seed", str(self.seed)]
        defaults = RunConfig(self.algo, self.dataset)
        for name in ("preset", "batch", "minari_path", "eval_every", "eval_episodes", "final_episodes", "log_every",
                     "checkpoint_every", "max_abs_q", "device", "holdout", "out"):
            value = getattr(self, name)
            if value is not None and value != getattr(defaults, name):
                words += [f"--{name.replace('_', '-')}", str(value)]
        for key, value in self.overrides.items():
            words += ["--set", f"{key}={json.dumps(value)}"]
        words += [f"--{name.replace('_', '-')}" for name in ("compile", "clip_actions", "tensorboard", "overwrite")
                  if getattr(self, name)]
        return words


@dataclass
class RunResult:
    """A finished (or diverged) run: its folder, and its summary.json when it finished."""

    out: Path
    summary: dict[str, Any] | None
    diverged: str | None = None  # why training stopped early (its folder keeps the last good checkpoint)

    @property
    def ok(self) -> bool:
        return self.diverged is None and self.summary is not None


@dataclass
class SeedsResult:
    """`train_seeds`: the folder of the seed_N/ runs and its summary.json (`seeds_summary`)."""

    out: Path
    summary: dict[str, Any]

    @property
    def ok(self) -> bool:
        return all(r["status"] == "ok" for r in self.summary["runs"])


# ---------------------------------------------------------------------- one run
def read_run(run_dir: str | Path) -> dict[str, Any]:
    """run.json of a run folder (RunSetupError when the folder is not one)."""
    run_file = Path(run_dir) / "run.json"
    if not run_file.exists():
        raise RunSetupError(f"{run_dir}: no run.json there, so it is not a run folder of `offline-rl train`; start "
                            "a new run instead")
    return read_json(run_file)


def config_from_run(run: dict[str, Any], out: str | Path, steps: int | None = None, **options: Any) -> RunConfig:
    """The RunConfig that continues the run recorded in `run` (run.json) in `out`: its own options, `steps`
    (None: as recorded), the unrecorded `options` (device, compile, clip_actions, tensorboard) and, in
    `options`, a `minari_path` that replaces the recorded one (the data moved; None: keep it)."""
    defaults = RunConfig(run["algo"], run["args"]["dataset"])
    recorded = {k: run["args"].get(k, getattr(defaults, k)) for k in RUN_ARGS}  # older run.json: fewer fields
    if steps is not None:
        recorded["steps"] = steps
    if options.get("minari_path") is None:  # --minari-path on a resume: where the data is now (None: as recorded)
        options.pop("minari_path", None)
    return RunConfig(algo=run["algo"], out=str(out), overrides=dict(run["config"]), **{**recorded, **options})


def train_run(config: RunConfig) -> RunResult:
    """Train one run into `config.run_dir()`: run.json, checkpoints, metrics.csv, then summary.json and
    training_curves.png. Raises RunSetupError (nothing written) for a run that cannot start; a run that
    diverges returns with `diverged` set. Ctrl-C (`training.TrainingInterrupted`) leaves a checkpoint and
    propagates."""
    return _train(config, recorded=None)


def resume(run_dir: str | Path, steps: int | None = None, **options: Any) -> RunResult:
    """Continue the run in `run_dir` from its checkpoint, with its recorded options; `steps` may extend it
    (never below the steps done). The result equals one uninterrupted run of as many steps. `options`: the
    RunConfig fields run.json does not record (device, compile, clip_actions, tensorboard), and `minari_path`:
    where the dataset is now, when not where run.json says (run.json then records the new folder)."""
    run_dir = Path(run_dir)
    run = read_run(run_dir)
    if steps is not None:
        from offline_rl.checkpoints import load_checkpoint

        ckpt = run_dir / "checkpoint.pt"
        done = int(load_checkpoint(ckpt)["step"]) if ckpt.exists() else 0
        if steps < done:
            raise RunSetupError(f"--steps {steps} is fewer than the {done} steps {run_dir} has already trained; give "
                                f"--steps >= {done}")
    return _train(config_from_run(run, run_dir, steps, **options), recorded=run)


def check_tensorboard(wanted: bool) -> None:
    """RunSetupError saying what to install, when `wanted` and TensorBoard is missing."""
    if wanted and not train_log.tensorboard_available():
        raise RunSetupError(train_log.TENSORBOARD_MISSING)


def with_data_folder(config: RunConfig) -> RunConfig:
    """`config` with the folder its dataset is read from written out: `minari_path`, else MINARI_DATASETS_PATH
    when set (so run.json names the folder actually used and a resume in another shell finds the data), else
    None (Minari's own default, ~/.minari/datasets)."""
    if config.minari_path is None and os.environ.get("MINARI_DATASETS_PATH"):
        return dataclasses.replace(config, minari_path=os.environ["MINARI_DATASETS_PATH"])
    return config


def agent_options(config: RunConfig, recorded_config: dict[str, Any] | None = None) -> tuple[str | None, dict]:
    """(preset, overrides) that `build` makes a run's agent from: a resumed run's recorded config (exactly the agent
    that was checkpointed), else the run's preset and overrides (`batch` as `batch_size`, under them)."""
    if recorded_config is not None:
        return None, dict(recorded_config)
    return config.preset, {"batch_size": config.batch, **config.overrides} if config.batch else dict(config.overrides)


def build(algo: Any, dataset: Any, seed: int, preset: str | None = None, overrides: dict[str, Any] | None = None,
          *, device: str | None = None, minari_path: str | None = None, clip_actions: bool = False) -> tuple[Any, Any]:
    """One seed's agent and the sampler of its batches, built as `offline-rl train` builds them:
    `seed_everything(seed)`, the algorithm's `make_agent(spec, preset=preset, dataset=dataset, **overrides)`, then
    its sampler (`algos.sampler_for`, seeded by `seed`).

    `algo`: a name in `algos.ALGOS`, or an algorithm of the caller's own: any object with the protocol's
    `make_agent(spec, device, preset, dataset, **overrides)` and, optionally, `make_sampler(dataset, agent, seed)`
    (`offline_rl.algos`; without it, an EpochSampler of the agent's batch size), e.g. exercise 1's agent with the
    learner's loss (`course.cartpole.LossFnAlgo`) or exercise 3's DT with the learner's parts. One build path,
    so a custom agent is seeded and sampled exactly as the package's are.

    `dataset`: an in-memory `OfflineDataset` (moved to `device` when given; the agent goes where the data is) or a
    Minari id (read from `minari_path` onto `device`, default cuda when available; `clip_actions` clips its
    actions into the action space). RunSetupError for an unknown algorithm.

        agent, sampler = runs.build("cql", dataset, seed=0, overrides={"cql_alpha": 1.0})
        runs.fit(*updaters.make_updater([agent], [sampler]), LoopConfig(steps=3000), seeds=[0])
    """
    from offline_rl import algos
    from offline_rl.data import DatasetSpec, OfflineDataset

    if isinstance(algo, str):
        try:
            module = algos.get_algo(algo)
        except ValueError as e:
            raise RunSetupError(str(e)) from None
    else:
        module = algo
    if isinstance(dataset, str):
        dataset = OfflineDataset.from_minari(dataset, minari_path=minari_path, device=get_device(device),
                                             clip_actions=clip_actions)
    elif device is not None:
        dataset = dataset.to(get_device(device))
    seed_everything(seed)
    agent = module.make_agent(DatasetSpec.from_dataset(dataset), device=dataset.device, preset=preset, dataset=dataset,
                              **(overrides or {}))
    return agent, algos.sampler_for(module, dataset, agent, seed)


def fit(updater: Any, sampler: Any, loop: LoopConfig, *, seeds: Sequence[int],
        out_dirs: Sequence[str | Path] | None = None, eval_env: Callable[..., Any] | None = None,
        resume: bool = False, spec: Any = None, progress: bool = True,
        window_metrics: Callable[[Any], dict[str, float]] | None = None) -> list[dict[str, Any]]:
    """Train a ready updater (`updaters.make_updater`: one agent, or K seeds stacked as one) on `sampler`'s
    batches with `loop`'s options: the run API's door to the loop (`training.train_agents`, which documents the
    rest). `spec` (the data's DatasetSpec) gives the reference scores of normalized returns. One result per seed:
    its `log`, `final` and `last_eval` evaluations, speeds, and `diverged` (the message, when it stopped early)."""
    from offline_rl.training import train_agents

    return train_agents(updater, sampler, loop, seeds=seeds, out_dirs=out_dirs, eval_env=eval_env, resume=resume,
                        ref_min_score=getattr(spec, "ref_min_score", None),
                        ref_max_score=getattr(spec, "ref_max_score", None), progress=progress,
                        window_metrics=window_metrics)


def finished_summary(config: RunConfig, agent: Any, sampler: Any, spec, device, res: dict[str, Any],
                     eval_env: Callable[..., Any] | None, dataset) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """A finished seed's summary.json (`summary_record`, with its evaluation note and Q check) and its Q check."""
    summary = summary_record(config, agent.config, spec, device, res, episode_filter=episode_filter_of(sampler))
    if eval_env is None:
        summary["evaluation"] = NO_ENVIRONMENT
    q_check = q_check_record(res["log"], sampler_dataset(sampler, dataset), agent.config)
    if q_check is not None:
        summary["q_check"] = q_check
    return summary, q_check


def _train(config: RunConfig, recorded: dict[str, Any] | None) -> RunResult:
    from offline_rl import algos, training, updaters
    from offline_rl.data import DatasetSpec, OfflineDataset

    config = with_data_folder(config)
    resuming = recorded is not None
    out = config.run_dir()
    check_tensorboard(config.tensorboard)
    try:  # every check that needs no data comes before anything is written
        algos.get_algo(config.algo)  # (an unknown name fails here, before anything is written)
        device = get_device(config.device)
        check_out_dir(out, overwrite=config.overwrite, resume=resuming)
    except (ValueError, FileExistsError) as e:
        raise RunSetupError(str(e)) from None
    configure_threads()
    ds = OfflineDataset.from_minari(config.dataset, minari_path=config.minari_path, device=device,
                                    clip_actions=config.clip_actions)
    heldout = None
    if config.holdout:
        try:
            ds, heldout = ds.split_episodes(config.holdout, seed=config.seed)
        except ValueError as e:
            raise RunSetupError(f"--holdout {config.holdout}: {e}") from None
    spec = DatasetSpec.from_dataset(ds)
    eval_env = evaluation_env(spec, config, out)  # a log with no environment: evaluation off, said before step 1
    preset, overrides = agent_options(config, None if recorded is None else recorded["config"])
    agent, sampler = build(config.algo, ds, config.seed, preset, overrides)
    if heldout is not None and not hasattr(agent, "heldout_metrics"):
        raise RunSetupError(f"--holdout: {config.algo} has no loss to measure on held-out episodes (an agent's "
                            "`heldout_metrics(dataset)`, which every algorithm of `offline-rl train` has)")
    # One agent: its own step, with --compile compiled (the whole update, or the loss; eager stays the default)
    updater, batches = updaters.make_updater([agent], [sampler], compile=config.compile)
    kept = episode_filter_of(sampler)
    prepare_out_dir(out, overwrite=config.overwrite, resume=resuming)
    write_json(out / "run.json", run_record(config, agent.config, spec, device, episode_filter=kept))
    print(f"training {config.algo} on {config.dataset} ({len(ds)} transitions, {ds.n_episodes} episodes) for "
          f"{config.steps} steps on {device}; writing to {out}")
    if kept:
        print(episode_filter_text(kept))
    if heldout is not None:
        print(f"holding out {heldout.n_episodes} of {ds.n_episodes + heldout.n_episodes} episodes ({len(heldout)} "
              f"transitions, seed {config.seed}); their loss is logged every {config.log_every} steps")
    res = fit(updater, batches, config.loop, seeds=[config.seed], out_dirs=[out], eval_env=eval_env,
              resume=resuming and (out / "checkpoint.pt").exists(),  # none: stopped before step 1
              spec=spec, window_metrics=None if heldout is None else lambda a: a.heldout_metrics(heldout))[0]
    if res["diverged"]:
        print(f"\ntraining diverged: {res['diverged']}", file=sys.stderr)
        return RunResult(out, None, diverged=res["diverged"])
    final = res["final"] or {}
    summary, q_check = finished_summary(config, agent, sampler, spec, device, res, eval_env, ds)
    if heldout is not None:
        summary["holdout"] = heldout_record(heldout, res["log"], key=getattr(agent, "heldout_key", None))
        h = summary["holdout"]
        print(f"held-out {h['metric']}: {h['final_loss']:.4g} at the end, lowest {h['best_loss']:.4g} at step "
              f"{h['best_step']}")
    write_json(out / "summary.json", summary)
    plot_run(out, res["log"], config.algo, possible=possible_returns(ds, spec.max_episode_steps),
             final_returns=final.get("returns"), final_step=config.steps, q_check=q_check)
    print(f"done: {training.result_line(res)}\nsummary: {out / 'summary.json'}")
    if q_check is not None:
        print(f"Q check: {q_check['message']}")
    return RunResult(out, summary)


NO_ENVIRONMENT = "off: the dataset records no environment"


def evaluation_env(spec, config: RunConfig, out: Path) -> Callable[..., Any] | None:
    """The environment maker the run evaluates in (`spec.make_env`), or None when the dataset records no
    environment (a learner's own log, made with `create_dataset_from_buffers(..., env=None)`). Then evaluation
    is turned off with one line before the first step, rather than refused: such a log has no simulator to
    evaluate in, and the training, its checkpoint and its Q check are what the run is for; `offline-rl
    evaluate DIR --env ID` evaluates it later in an environment the user names."""
    if spec.env_spec_json is not None:
        return spec.make_env
    if config.eval_every or config.final_episodes:
        print(f"{config.dataset} records no environment (it was made with env=None): evaluation is off, no "
              f"periodic or final returns; evaluate the run later with `offline-rl evaluate {out} --env ENV_ID`, "
              "or choose among runs without an environment with `offline-rl select`")
    return None


def sampler_dataset(sampler: Any, dataset):
    """The transitions a sampler draws from (bc's `top_fraction` keeps some episodes), else `dataset`."""
    drawn = getattr(sampler, "dataset", None)
    return dataset if drawn is None else drawn


def q_check_record(log: dict[str, Any], dataset, agent_config) -> dict[str, Any] | None:
    """summary.json's "q_check": the run's last logged Q beside what the data allows (`OfflineDataset.value_bounds`
    with the agent's gamma), and whether it left it. None for an agent without Q (no `gamma`, no `q_mean`).

    `outside_bound`: the last window's largest Q (`q_max`, over every action, else `q_data_max`) above
    max(r_max, r_max / (1 - gamma)), or its mean Q at the data's actions (`q_mean`) below
    min(r_min, r_min / (1 - gamma)): a value no return allows. (Not the smallest Q over every action: CQL pushes
    the actions the data never took down on purpose.) `above_data_returns`: its mean Q at the data's actions above
    the data's largest discounted return, a warning sign (lessons 1-2) though not proof. A tolerance of 1e-3 of
    the bound's scale keeps round-off at a bound (CartPole's 1 / (1 - gamma)) from counting.
    """
    gamma, metrics = getattr(agent_config, "gamma", None), log.get("metrics", {})
    if gamma is None or not metrics.get("q_mean"):
        return None
    high_key = next((k for k in ("q_max", "q_data_max") if metrics.get(k)), "q_mean")
    bounds = dataset.value_bounds(float(gamma))
    q_mean, q_high = float(metrics["q_mean"][-1]), float(metrics[high_key][-1])
    tol = 1e-3 * max(abs(bounds["lower"]), abs(bounds["upper"]), 1.0)
    above, below = q_high > bounds["upper"] + tol, q_mean < bounds["lower"] - tol
    above_data = q_mean > bounds["data_discounted_return_max"] + tol
    allowed = (f"[{bounds['lower']:.4g}, {bounds['upper']:.4g}] (rewards in [{bounds['reward_min']:.4g}, "
               f"{bounds['reward_max']:.4g}], gamma {gamma:g})")
    data = (f"the data's discounted returns span [{bounds['data_discounted_return_min']:.4g}, "
            f"{bounds['data_discounted_return_max']:.4g}], mean {bounds['data_discounted_return_mean']:.4g}")
    if above or below:
        side = f"{high_key} {q_high:.4g} is above" if above else f"q_mean {q_mean:.4g} is below"
        message = (f"Q LEAVES WHAT THE REWARDS ALLOW: the last {side} every value the rewards allow, {allowed}; "
                   f"no return can be that, so do not trust these values ({data})")
    elif above_data:
        message = (f"Q is above the data's returns: the last q_mean {q_mean:.4g} is above the largest discounted "
                   f"return of any logged step ({data}); possible for a better policy, but the warning sign of "
                   "lessons 1-2: check it (offline-rl select)")
    else:
        message = f"the last q_mean {q_mean:.4g} and {high_key} {q_high:.4g} lie within {allowed}; {data}"
    return {**bounds, "q_mean_last": q_mean, f"{high_key}_last": q_high,
            f"{high_key}_largest": float(np.max(metrics[high_key])), "outside_bound": bool(above or below),
            "above_data_returns": bool(above_data), "message": message}


def heldout_record(heldout, log: dict[str, Any], key: str | None = None) -> dict[str, Any]:
    """summary.json's "holdout": the split (`OfflineDataset.split_episodes`) and, of every held-out metric
    logged, the lowest value and its step and the last value (of `key`, the agent's `heldout_key`, else the first
    metric: `metric`, `best_*`, `final_loss`)."""
    names = [k for k in log["metrics"] if k.startswith("heldout_")]
    out: dict[str, Any] = {**heldout.metadata["holdout"], "transitions_heldout": len(heldout), "metrics": {}}
    for name in names:
        values = np.asarray(log["metrics"][name], dtype=float)
        i = int(np.nanargmin(values))
        out["metrics"][name] = {"best_step": int(log["steps"][i]), "best": float(values[i]), "final": float(values[-1])}
    if names:
        chosen = key if key in out["metrics"] else names[0]
        first = out["metrics"][chosen]
        out.update(metric=chosen, best_step=first["best_step"], best_loss=first["best"], final_loss=first["final"])
    return out


def possible_returns(ds, max_steps: int | None) -> tuple[float, float] | None:
    """What an episode's return can be, if the environment pays what the data's rewards span:
    [T * min(r_min, 0), T * max(r_max, 0)] for episodes of at most T steps ([0, 500] on CartPole)."""
    if not max_steps or len(ds) == 0:
        return None
    r_min, r_max = float(ds.rewards.min()), float(ds.rewards.max())
    return max_steps * min(r_min, 0.0), max_steps * max(r_max, 0.0)


def episode_filter_of(sampler: Any) -> dict[str, Any] | None:
    """Which episodes a run trains on when its algorithm keeps only some (bc's `top_fraction`): the record of
    `OfflineDataset.top_episodes` on the sampler's data; None when it trains on all of them."""
    return getattr(getattr(sampler, "dataset", None), "metadata", {}).get("episode_filter")


def episode_filter_text(kept: dict[str, Any]) -> str:
    """One line for the console: what `episode_filter_of` kept."""
    return (f"keeping the best {kept['top_fraction']:g} of the episodes by return: {kept['episodes_kept']} of "
            f"{kept['episodes_total']} episodes, {kept['transitions_kept']} of {kept['transitions_total']} "
            f"transitions, return >= {kept['return_threshold']:.6g} (mean {kept['kept_return_mean']:.6g}, the "
            f"data's {kept['return_mean']:.6g})")


def run_record(config: RunConfig, agent_config, spec, device,
               episode_filter: dict[str, Any] | None = None) -> dict[str, Any]:
    """run.json of a run folder (what `evaluate`, `resume` and `load_run` read); `episode_filter`
    (`episode_filter_of`) when the run trained on some of the episodes only."""
    run = {"algo": config.algo, "args": {k: getattr(config, k) for k in RUN_ARGS}, "device": str(device),
           "config": dataclasses.asdict(agent_config), "spec": dataclasses.asdict(spec)}
    if episode_filter is not None:
        run["episode_filter"] = episode_filter
    return run


def summary_record(config: RunConfig, agent_config, spec, device, res: dict[str, Any],
                   episode_filter: dict[str, Any] | None = None) -> dict[str, Any]:
    """summary.json of a run folder.

    Speed: `train_steps_per_s` is the steady state (the steps after the first log window, over their
    seconds), `warmup_seconds` / `warmup_steps` the first log window (allocations, torch.compile's
    compilation), `train_steps_per_s_overall` all steps over all training seconds (`train_seconds`);
    evaluations and checkpoints are not training time. Returns: `final_*` is the final evaluation
    (`final_episodes` episodes after the last step); `last_eval_*` is the last periodic evaluation
    (`last_eval_episodes` episodes at step `last_eval_step`), where the curve of training_curves.png ends.
    """
    final = res["final"] or {}
    last = res.get("last_eval") or {}
    speed_and_last_eval = {
        "train_steps_per_s_overall": res.get("train_steps_per_s_overall"),
        "warmup_seconds": res.get("warmup_seconds"), "warmup_steps": res.get("warmup_steps"),
        "last_eval_step": last.get("step"), "last_eval_episodes": last.get("episodes"),
        "last_eval_return_mean": last.get("return_mean"), "last_eval_return_std": last.get("return_std")}
    run = run_record(config, agent_config, spec, device)
    return {**({"episode_filter": episode_filter} if episode_filter is not None else {}),
        "algo": config.algo, "dataset": config.dataset, "seed": config.seed, "device": run["device"],
        "steps": config.steps, "config": run["config"], "run_args": run["args"],
        "train_steps_per_s": res["train_steps_per_s"], "train_seconds": res["train_seconds"], **speed_and_last_eval,
        "final_return_mean": final.get("return_mean"), "final_return_std": final.get("return_std"),
        "final_normalized_score": final.get("normalized_mean"), "final_normalized_std": final.get("normalized_std"),
        "final_returns": final.get("returns"), "final_episodes": final.get("episodes"),
        "eval_episodes_per_s": final.get("episodes_per_s"), "eval_steps_per_s": final.get("steps_per_s"),
        "max_episode_steps": spec.max_episode_steps, "curves": res["log"], "versions": versions(),
    }


def plot_run(out: Path, log: dict, title: str, possible: tuple[float, float] | None = None,
             final_returns: Sequence[float] | None = None, final_step: int | None = None,
             q_check: dict[str, Any] | None = None) -> Path:
    """OUT/training_curves.png (`offline_rl.plotting.training_curves`; with `q_check`, its Q panel)."""
    from offline_rl import plotting

    return plotting.training_curves(log, title, out / "training_curves.png", possible=possible,
                                    final_returns=final_returns, final_step=final_step, q_check=q_check)


def load_run(run_dir: str | Path, device=None):
    """Rebuild a finished run's agent from its folder: (agent, spec, run dict)."""
    from offline_rl import algos
    from offline_rl.checkpoints import load_checkpoint
    from offline_rl.data import DatasetSpec

    run_dir = Path(run_dir)
    if not (run_dir / "run.json").exists():
        raise RunSetupError(f"{run_dir} holds no run.json; is it the --out folder of `offline-rl train`?")
    run = read_run(run_dir)
    device = get_device(device)
    spec = DatasetSpec(**run["spec"])
    agent = algos.get_algo(run["algo"]).make_agent(spec, device=device, **run["config"])
    agent.load_state_dict(load_checkpoint(run_dir / "checkpoint.pt", map_location=device)["agent"])
    return agent, spec, run


def spec_with_env(spec, env_id: str):
    """`spec` (a run's DatasetSpec) evaluated in the environment `env_id` instead of the one recorded with the
    data (`offline-rl evaluate DIR --env ID`, for a log that records none). RunSetupError when the id is unknown
    or its spaces do not fit the agent's (observation size, action count or size)."""
    try:  # the package's own environments (offline_rl/...) are registered by importing offline_rl
        env = gym.make(env_id)
    except gym.error.Error as e:
        raise RunSetupError(f"--env {env_id}: {e}") from None
    obs_size = int(np.prod(env.observation_space.shape or (0,)))
    space = env.action_space
    env.close()
    if obs_size != spec.obs_dim:
        raise RunSetupError(f"--env {env_id}: its observations have {obs_size} numbers, the run's data {spec.obs_dim}: "
                            "name the environment the log was recorded in")
    if spec.discrete != isinstance(space, gym.spaces.Discrete) or (
            spec.discrete and int(space.n) != spec.n_actions) or (
            not spec.discrete and int(np.prod(space.shape)) != spec.action_dim):
        raise RunSetupError(f"--env {env_id}: its action space {space} does not fit the run's actions ("
                            f"{f'{spec.n_actions} discrete' if spec.discrete else f'{spec.action_dim} continuous'})")
    return dataclasses.replace(spec, env_spec_json=env.spec.to_json(), env_id=env.spec.id,
                               max_episode_steps=env.spec.max_episode_steps)


# ---------------------------------------------------------------------- several seeds
def seeds_dir(config: RunConfig, seeds: Sequence[int]) -> Path:
    """The folder of a multi-seed run: `out`, else runs/<algo>_<dataset>_seeds<first>-<last>."""
    return Path(config.out or Path("runs") / f"{config.algo}_{config.dataset.replace('/', '_')}_seeds"
                                             f"{_seeds_label(list(seeds))}")


def train_seeds(config: RunConfig, seeds: Sequence[int]) -> SeedsResult:
    """`offline-rl train ALGO ... --seeds 0,1,2,3`: the seeds of `config` (its `seed` is ignored) trained
    stacked in one process where the algorithm allows (`offline_rl.stacked`), else one run after another.
    Writes `DIR/seed_N/` (ordinary run folders) and `DIR/summary.json`; a seed that diverges keeps its
    last good checkpoint and is marked failed."""
    return _train_seeds(config, list(seeds), recorded=None)


def resume_seeds(folder: str | Path, seeds: Sequence[int], steps: int | None = None, **options: Any) -> SeedsResult:
    """Continue a multi-seed run in `folder` (its seed_N/ folders; `steps` may extend it). Stacked seeds all
    need their run.json; one after another, a seed that never started trains from its first step."""
    folder = Path(folder)
    seeds = list(seeds)
    recorded = {s: read_run(folder / f"seed_{s}") for s in seeds if (folder / f"seed_{s}" / "run.json").exists()}
    if not recorded:
        raise RunSetupError(f"{folder} holds no seed_N/run.json for seeds {seeds}: nothing to resume; train them "
                            "without resuming")
    config = config_from_run(next(iter(recorded.values())), folder, steps, **options)
    return _train_seeds(config, seeds, recorded)


def _train_seeds(config: RunConfig, seeds: list[int], recorded: dict[int, dict] | None) -> SeedsResult:
    from offline_rl import algos, updaters
    from offline_rl.data import DatasetSpec, OfflineDataset

    out = seeds_dir(config, seeds)
    config = with_data_folder(config)
    check_tensorboard(config.tensorboard)
    try:
        algos.get_algo(config.algo)
    except ValueError as e:
        raise RunSetupError(str(e)) from None
    t_start, load_start = time.perf_counter(), os.getloadavg()
    reason = None  # whether the seeds stack, decided here once: the run's own reasons, then `updaters.why_not_stacked`
    if config.holdout:  # each seed holds out its own episodes: train_run splits and checks
        reason = "--holdout: each seed holds out its own episodes"
    if reason is None and recorded is not None and len(recorded) < len(seeds):
        reason = f"seed(s) {[s for s in seeds if s not in recorded]} never started: they train from step 0"
    agents = samplers = spec = device = None
    if reason is None:
        configure_threads()
        device = get_device(config.device)
        ds = OfflineDataset.from_minari(config.dataset, minari_path=config.minari_path, device=device,
                                        clip_actions=config.clip_actions)
        spec = DatasetSpec.from_dataset(ds)
        built = [build(config.algo, ds, s, *agent_options(config, None if recorded is None else recorded[s]["config"]))
                 for s in seeds]  # each seed as `train_run` builds it
        agents, samplers = [agent for agent, _ in built], [sampler for _, sampler in built]
        reason = updaters.why_not_stacked(agents, samplers, compile=config.compile)
    if reason is not None:
        print(f"training seeds {seeds} one after another ({reason})")
        results = []
        for s in seeds:
            folder = out / f"seed_{s}"
            if recorded is not None and s in recorded:
                res = resume(folder, steps=config.steps, device=config.device, compile=config.compile,
                             clip_actions=config.clip_actions, tensorboard=config.tensorboard,
                             minari_path=config.minari_path)
            else:
                seed_config = dataclasses.replace(config, seed=s, out=str(folder))
                if recorded is not None:  # resuming: a seed that never started may have left an empty folder
                    seed_config.overwrite = True
                res = train_run(seed_config)
            results.append(_seed_result(folder, s, 0 if res.ok else 1, res.diverged))
        mode = "sequential"
    else:
        eval_env = evaluation_env(spec, config, out / "seed_N")  # no environment: said before the first step
        print(f"training {len(seeds)} seeds of {config.algo} stacked in one process on {config.dataset} "
              f"({len(ds)} transitions) for {config.steps} steps; writing to {out}/seed_N")
        kept = episode_filter_of(samplers[0])  # the seeds share one filtered dataset
        if kept:
            print(episode_filter_text(kept))
        results = _train_stacked_runs(config, seeds, agents, samplers, spec, device, out,
                                      resuming=recorded is not None, eval_env=eval_env)
        mode = "stacked"
    wall = time.perf_counter() - t_start
    summary = seeds_summary(config.algo, config.dataset, seeds, results, mode, config.steps)
    summary.update({"wall_seconds": wall, "load_average_start": load_start, "load_average_end": os.getloadavg()})
    summary["versions"] = versions()
    write_json(out / "summary.json", summary)
    fr = summary["final_return"]
    msg = f"{len(seeds)} seeds ({mode}): {summary['train_seed_steps_per_s'] or 0:.0f} seed-steps/s"
    if fr:
        msg += f"; final return {fr['mean']:.1f} +- {fr['std']:.1f} over seeds"
    print(f"{msg}\nsummary: {out / 'summary.json'}")
    return SeedsResult(out, summary)


def _seeds_label(seeds: list[int]) -> str:
    return f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else "_".join(map(str, seeds))


def _train_stacked_runs(config: RunConfig, seeds, agents, samplers, spec, device, out: Path,
                        resuming: bool, eval_env: Callable[..., Any] | None) -> list[dict]:
    """The stacked training of `train_seeds`, writing each seed's run folder as `train_run` does."""
    from offline_rl.updaters import make_updater

    dirs = [out / f"seed_{s}" for s in seeds]
    seed_configs = [dataclasses.replace(config, seed=s, out=str(d)) for s, d in zip(seeds, dirs)]
    for d, c, agent, sampler in zip(dirs, seed_configs, agents, samplers):
        prepare_out_dir(d, overwrite=config.overwrite, resume=resuming)
        write_json(d / "run.json", run_record(c, agent.config, spec, device, episode_filter=episode_filter_of(sampler)))
    # Ctrl-C (TrainingInterrupted) propagates to the caller, which says what was saved and how to continue
    # K seeds stacked as one (`_train_seeds` decided it), with --compile as one compiled pure function
    updater, batches = make_updater(agents, samplers, compile=config.compile)
    res = fit(updater, batches, config.loop, seeds=seeds, out_dirs=dirs, eval_env=eval_env, resume=resuming, spec=spec)
    results = []
    for d, s, c, agent, sampler, r in zip(dirs, seeds, seed_configs, agents, samplers, res):
        if r["diverged"]:
            print(f"seed {s}: training diverged: {r['diverged']}", file=sys.stderr)
            results.append(_seed_result(d, s, 1, r["diverged"]))
            continue
        summary, q_check = finished_summary(c, agent, sampler, spec, device, r, eval_env, sampler.dataset)
        if q_check is not None:
            print(f"seed {s}: Q check: {q_check['message']}")
        write_json(d / "summary.json", summary)
        plot_run(d, r["log"], config.algo, q_check=q_check)
        results.append(_seed_result(d, s, 0))
    return results


def _seed_result(folder: Path, seed: int, rc: int, message: str | None = None) -> dict[str, Any]:
    """One seed's line in DIR/summary.json (read from its run folder)."""
    row: dict[str, Any] = {"seed": seed, "dir": folder.name, "status": "ok" if rc == 0 else "failed",
                           "final_return_mean": None, "final_normalized_score": None, "train_steps_per_s": None,
                           "train_seconds": None, "steps": None}
    if rc == 0 and (folder / "summary.json").exists():
        s = read_json(folder / "summary.json")
        row.update({k: s.get(k) for k in ("final_return_mean", "final_normalized_score", "train_steps_per_s",
                                          "train_seconds", "steps")})
    else:
        row["error"] = message or f"exit status {rc}"
    return row


def aggregate(values: Sequence[float | None]) -> dict[str, Any] | None:
    """{"mean", "std" (over seeds, ddof 0), "n", "values"} of the values that are not None; None if none are."""
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return None
    return {"mean": float(np.mean(vals)), "std": float(np.std(vals)), "n": len(vals), "values": vals}


def seeds_summary(algo: str, dataset: str, seeds: list[int], results: list[dict], mode: str,
                  steps: int) -> dict[str, Any]:
    """DIR/summary.json of `train_seeds`: per-seed rows, mean +- std over seeds, seed-steps per second."""
    ok = [r for r in results if r["status"] == "ok"]
    if mode == "stacked":  # the seeds trained at the same time: seeds x steps over one training time
        secs = max((r["train_seconds"] or 0.0) for r in ok) if ok else 0.0
    else:  # one after another: the sum of their training times
        secs = sum((r["train_seconds"] or 0.0) for r in ok)
    done = sum(r["steps"] or 0 for r in ok)
    return {"algo": algo, "dataset": dataset, "seeds": seeds, "mode": mode, "steps": steps, "runs": results,
            "final_return": aggregate([r["final_return_mean"] for r in ok]),
            "final_normalized": aggregate([r["final_normalized_score"] for r in ok]),
            "train_seed_steps_per_s": done / secs if secs > 0 else None, "train_seconds": secs}


__all__ = ["RUN_ARGS", "RunConfig", "RunResult", "RunSetupError", "SeedsResult", "build", "config_from_run", "fit",
           "load_run", "read_run", "resume", "resume_seeds", "run_record", "seeds_summary", "summary_record",
           "train_run", "train_seeds"]
