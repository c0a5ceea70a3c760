"""`offline-rl`: run lessons, exercises and checks; train, evaluate; collect and describe datasets."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import runpy
import sys
import time
from pathlib import Path
from typing import Sequence

from offline_rl import course


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are one line (with what exists) and exit status 2."""

    def error(self, message: str):  # noqa: D401
        cmds = "lessons, lesson, exercise, solution, check, train, evaluate, dataset"
        sys.stderr.write(f"{self.prog}: error: {message} (commands: {cmds}; see offline-rl --help)\n")
        raise SystemExit(2)


def _fail(message: str, code: int = 2):
    sys.stderr.write(f"offline-rl: error: {message}\n")
    raise SystemExit(code)


def _numbers(items) -> str:
    return ", ".join(str(x.number) for x in items)


# ---------------------------------------------------------------------- lessons and exercises
def cmd_lessons(_args) -> int:
    for lesson in course.LESSONS:
        exists = course.lesson_path(lesson).exists()
        print(f"{lesson.number}  {lesson.title}" + ("" if exists else "   (not written yet)"))
    return 0


def _find(items, number: int, kind: str):
    for x in items:
        if x.number == number:
            return x
    _fail(f"there is no {kind} {number}; {kind}s: {_numbers(items)}")


def _run_script(path: Path, argv: Sequence[str], what: str) -> int:
    if not path.exists():
        _fail(f"{what} file {path} is not in this checkout (install the package with `pip install -e .` from the "
              "repository so lessons/, exercises/ and solutions/ are found)")
    old_argv, old_path = sys.argv, list(sys.path)
    sys.argv = [str(path), *argv]
    sys.path.insert(0, str(path.parent))
    try:
        runpy.run_path(str(path), run_name="__main__")
    except SystemExit as e:
        return int(e.code or 0) if not isinstance(e.code, str) else (print(e.code, file=sys.stderr) or 1)
    except NotImplementedError as e:  # an exercise stub: say what to write, not a traceback
        sys.stderr.write(f"\n{what}: a part is still a stub: {e}\nFill in the `# YOUR CODE HERE` parts of {path}, "
                         f"then run it again (or `offline-rl check {what.split()[-1]}`).\n")
        return 1
    finally:
        sys.argv, sys.path[:] = old_argv, old_path
    return 0


def _lesson_argv(args) -> list[str]:
    argv = ["--seed", str(args.seed), "--device", args.device]
    if args.quick:
        argv.append("--quick")
    if args.out:
        argv += ["--out", args.out]
    return argv


def cmd_lesson(args) -> int:
    lesson = _find(course.LESSONS, args.number, "lesson")
    print(f"Lesson {lesson.number}: {lesson.title}\n")
    return _run_script(course.lesson_path(lesson), _lesson_argv(args) + list(getattr(args, "lesson_extra", [])),
                       f"lesson {lesson.number}")


def cmd_exercise(args, tree: str = "exercises") -> int:
    ex = _find(course.EXERCISES, args.number, "exercise")
    return _run_script(course.exercise_path(ex, tree), _lesson_argv(args), f"{tree[:-1]} {ex.number}")


def load_module_from(path: Path, name: str):
    if not path.exists():
        _fail(f"{path} does not exist")
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    try:
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(path.parent))
    return mod


def cmd_check(args) -> int:
    ex = _find(course.EXERCISES, args.number, "exercise")
    try:
        checker = importlib.import_module(ex.check)
    except ModuleNotFoundError:
        _fail(f"the check for exercise {ex.number} is not written yet")
    path = Path(args.file) if args.file else course.exercise_path(ex)
    learner = load_module_from(path, f"learner_ex{ex.number}")
    solution = load_module_from(course.exercise_path(ex, "solutions"), f"solution_ex{ex.number}")
    print(f"Checking exercise {ex.number} ({ex.title}) in {path}\n")
    result = checker.check(learner, solution)
    print(result.report())
    return 0 if result.ok else 1


# ---------------------------------------------------------------------- datasets
def cmd_dataset_collect(args) -> int:
    from offline_rl.collect import collect, save_collection

    t0 = time.perf_counter()
    c = collect(args.env, episodes=args.episodes, policy=args.policy, random_fraction=args.random_fraction,
                seed=args.seed)
    save_collection(c, args.id, minari_path=args.minari_path,
                    description=f"{args.env}, behaviour policy '{args.policy}' "
                                f"(random fraction {args.random_fraction}), seed {args.seed}")
    r = c.returns
    print(f"collected {len(c.episodes)} episodes ({sum(len(e['rewards']) for e in c.episodes)} steps) of {args.env} "
          f"in {time.perf_counter() - t0:.1f}s; return {r.mean():.1f} +- {r.std():.1f} (min {r.min():.0f}, "
          f"max {r.max():.0f}); random actions {c.random_mask.mean():.1%}; stored as Minari dataset '{args.id}'")
    return 0


def cmd_dataset_info(args) -> int:
    from offline_rl.data import OfflineDataset

    ds = OfflineDataset.from_minari(args.id, minari_path=args.minari_path, download=not args.no_download)
    info = ds.describe()
    width = max(map(len, info))
    for k, v in info.items():
        print(f"{k:<{width}}  {v}")
    return 0


# ---------------------------------------------------------------------- training and evaluation
def parse_overrides(items: Sequence[str] | None) -> dict:
    """`--set cql_alpha=5 --set hidden=[64,64]`: config fields, values read as JSON (else as strings)."""
    out = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects KEY=VALUE (a config field), got '{item}'")
        try:
            out[key.strip().replace("-", "_")] = json.loads(raw)
        except json.JSONDecodeError:
            out[key.strip().replace("-", "_")] = raw
    return out


def _default_out(algo: str, dataset_id: str, seed: int) -> str:
    return str(Path("runs") / f"{algo}_{dataset_id.replace('/', '_')}_seed{seed}")


def cmd_train(args) -> int:
    from offline_rl import algos
    from offline_rl.training import TrainingDiverged, TrainingInterrupted, train
    from offline_rl.utils import configure_threads, get_device, prepare_out_dir, read_json, seed_everything

    out = Path(args.resume or args.out or _default_out(args.algo, args.dataset, args.seed))
    run_file = out / "run.json"
    if args.resume:
        if not run_file.exists():
            _fail(f"--resume {out}: no run.json there; start a new run with --out")
        run = read_json(run_file)
        steps = args.steps  # --steps with --resume extends (or shortens) the run; the rest is the run's own
        for k in ("dataset", "minari_path", "preset", "steps", "seed", "eval_every", "eval_episodes",
                  "final_episodes", "checkpoint_every", "max_abs_q", "log_every", "batch"):
            setattr(args, k, run["args"][k])
        if steps is not None:
            args.steps = steps
    prepare_out_dir(out, overwrite=args.overwrite, resume=bool(args.resume))
    algo = algos.get_algo(args.algo)
    configure_threads()
    seed_everything(args.seed)
    device = get_device(args.device)

    from offline_rl.data import DatasetSpec, EpochSampler, OfflineDataset

    ds = OfflineDataset.from_minari(args.dataset, minari_path=args.minari_path, device=device,
                                    clip_actions=args.clip_actions)
    spec = DatasetSpec.from_dataset(ds)
    if args.resume:  # rebuild exactly the agent that was checkpointed
        agent = algo.make_agent(spec, device=device, dataset=ds, **run["config"])
    else:
        overrides = {"batch_size": args.batch} if args.batch else {}
        overrides.update(parse_overrides(args.set))
        agent = algo.make_agent(spec, device=device, preset=args.preset, dataset=ds, **overrides)
    sampler = (algo.make_sampler(ds, agent, args.seed) if hasattr(algo, "make_sampler")
               else EpochSampler(ds, agent.config.batch_size, seed=args.seed))
    run = {"algo": args.algo, "args": {k: getattr(args, k) for k in (
        "dataset", "minari_path", "preset", "steps", "seed", "eval_every", "eval_episodes", "final_episodes",
        "checkpoint_every", "max_abs_q", "log_every", "batch")}, "device": str(device),
        "config": dataclasses.asdict(agent.config), "spec": dataclasses.asdict(spec)}
    from offline_rl.utils import versions, write_json

    write_json(run_file, run)
    print(f"training {args.algo} on {args.dataset} ({len(ds)} transitions, {ds.n_episodes} episodes) for "
          f"{args.steps} steps on {device}; writing to {out}")
    try:
        res = train(agent, sampler, args.steps, out_dir=out, eval_env=spec.make_env, eval_every=args.eval_every,
                    eval_episodes=args.eval_episodes, final_episodes=args.final_episodes, seed=args.seed,
                    log_every=args.log_every, checkpoint_every=args.checkpoint_every, resume=bool(args.resume),
                    max_abs_q=args.max_abs_q, ref_min_score=spec.ref_min_score, ref_max_score=spec.ref_max_score)
    except TrainingInterrupted as e:
        print(f"\ninterrupted: {e}", file=sys.stderr)
        return 130
    except TrainingDiverged as e:
        print(f"\ntraining diverged: {e}", file=sys.stderr)
        return 1
    final = res["final"] or {}
    summary = {
        "algo": args.algo, "dataset": args.dataset, "seed": args.seed, "device": str(device),
        "steps": args.steps, "config": run["config"], "run_args": run["args"],
        "train_steps_per_s": res["train_steps_per_s"], "train_seconds": res["train_seconds"],
        "final_return_mean": final.get("return_mean"), "final_return_std": final.get("return_std"),
        "final_normalized_score": final.get("normalized_mean"), "final_normalized_std": final.get("normalized_std"),
        "final_returns": final.get("returns"), "final_episodes": final.get("episodes"),
        "eval_episodes_per_s": final.get("episodes_per_s"), "eval_steps_per_s": final.get("steps_per_s"),
        "max_episode_steps": spec.max_episode_steps, "curves": res["log"], "versions": versions(),
    }
    write_json(out / "summary.json", summary)
    _plot_run(out, res["log"], args.algo)
    msg = f"done: {res['train_steps_per_s']:.0f} train steps/s" if res["train_steps_per_s"] else "done"
    if final:
        msg += (f"; final return {final['return_mean']:.1f} +- {final['return_std']:.1f} "
                f"over {final['episodes']} episodes")
        if final.get("normalized_mean") is not None:
            msg += f" (normalized {final['normalized_mean']:.1f})"
    print(f"{msg}\nsummary: {out / 'summary.json'}")
    return 0


def _plot_run(out: Path, log: dict, title: str) -> None:
    from offline_rl import plotting

    loss_keys = [k for k in log["metrics"] if k.startswith("loss")]
    fig, axes = plotting.new_figure(ncols=2)
    for k in loss_keys:
        axes[0].plot(log["steps"], log["metrics"][k], label=k)
    axes[0].set_xlabel("training step")
    axes[0].set_ylabel("loss")
    axes[0].set_yscale("symlog")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"{title}: losses")
    if log["eval_steps"]:
        import numpy as np

        m, s = np.array(log["eval_return_mean"]), np.array(log["eval_return_std"])
        axes[1].plot(log["eval_steps"], m)
        axes[1].fill_between(log["eval_steps"], m - s, m + s, alpha=0.2)
    axes[1].set_xlabel("training step")
    axes[1].set_ylabel("evaluation return")
    axes[1].set_title(f"{title}: evaluation return")
    plotting.save(fig, out / "training_curves.png")


def load_run(run_dir: str | Path, device=None):
    """Rebuild a finished run's agent from its directory: (agent, spec, run dict)."""
    from offline_rl import algos
    from offline_rl.data import DatasetSpec
    from offline_rl.training import load_checkpoint
    from offline_rl.utils import get_device, read_json

    run_dir = Path(run_dir)
    if not (run_dir / "run.json").exists():
        _fail(f"{run_dir} holds no run.json; is it the --out folder of `offline-rl train`?")
    run = read_json(run_dir / "run.json")
    device = get_device(device)
    spec = DatasetSpec(**run["spec"])
    agent = algos.get_algo(run["algo"]).make_agent(spec, device=device, **run["config"])
    agent.load_state_dict(load_checkpoint(run_dir / "checkpoint.pt", map_location=device)["agent"])
    return agent, spec, run


def cmd_evaluate(args) -> int:
    from offline_rl.evaluation import evaluate
    from offline_rl.training import eval_seed
    from offline_rl.utils import configure_threads, write_json

    configure_threads()
    agent, spec, run = load_run(args.dir, args.device)
    seed = eval_seed(run["args"]["seed"] if args.seed is None else args.seed, run["args"]["steps"] + 1)
    res = evaluate(agent.policy(), spec.make_env, episodes=args.episodes, num_envs=args.num_envs, seed=seed,
                   ref_min_score=spec.ref_min_score, ref_max_score=spec.ref_max_score, progress=True)
    out = res.summary()
    write_json(Path(args.dir) / f"evaluate_{args.episodes}ep.json", out)
    msg = f"return {res.mean:.2f} +- {res.std:.2f} over {args.episodes} episodes of {spec.max_episode_steps} steps"
    if res.normalized is not None:
        msg += f"; normalized {res.normalized.mean():.1f}"
    print(msg + f"; {res.episodes_per_s:.1f} episodes/s")
    if args.video:
        from offline_rl.video import record_episode

        path = record_episode(agent.policy(), spec, args.video, seed=seed)
        print(f"video written to {path}")
    return 0


# ---------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="offline-rl", description=__doc__)
    sub = p.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("lessons", help="list the numbered lessons")
    s.set_defaults(fn=cmd_lessons)

    def run_opts(sp):
        sp.add_argument("number", type=int)
        sp.add_argument("--quick", action="store_true", help="a small budget, seconds to a minute")
        sp.add_argument("--seed", type=int, default=0)
        sp.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
        sp.add_argument("--out", default=None, help="output folder (default results/lesson_NN/)")

    s = sub.add_parser("lesson", help="run lesson N")
    run_opts(s)
    s.set_defaults(fn=cmd_lesson)
    s = sub.add_parser("exercise", help="run your exercise N (exercises/)")
    run_opts(s)
    s.set_defaults(fn=cmd_exercise)
    s = sub.add_parser("solution", help="run the reference solution of exercise N (solutions/)")
    run_opts(s)
    s.set_defaults(fn=lambda a: cmd_exercise(a, "solutions"))
    s = sub.add_parser("check", help="check your answer to exercise N against the solution")
    s.add_argument("number", type=int)
    s.add_argument("--file", default=None, help="check this file instead of exercises/<name>.py")
    s.set_defaults(fn=cmd_check)

    s = sub.add_parser("train", help="train an algorithm on a Minari dataset")
    s.add_argument("algo", help="naive-dqn, cql, iql, bc or dt")
    s.add_argument("--dataset", required=False, help="Minari dataset id, e.g. D4RL/pen/human-v2")
    s.add_argument("--minari-path", default=None, help="folder of local Minari datasets (MINARI_DATASETS_PATH)")
    s.add_argument("--preset", default=None, help="named hyper-parameter preset of the algorithm")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config field, e.g. --set cql_alpha=5 (repeatable; see run.json for the fields)")
    s.add_argument("--steps", type=int, default=None, help="training steps (default 50,000)")
    s.add_argument("--batch", type=int, default=None, help="batch size (default: the algorithm's)")
    s.add_argument("--eval-every", type=int, default=1000, help="0: no evaluation during training")
    s.add_argument("--eval-episodes", type=int, default=20)
    s.add_argument("--final-episodes", type=int, default=100)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    s.add_argument("--out", default=None, help="run folder (default runs/<algo>_<dataset>_seed<seed>)")
    s.add_argument("--log-every", type=int, default=100)
    s.add_argument("--checkpoint-every", type=int, default=5000, help="0: only at the end")
    s.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR from its checkpoint")
    s.add_argument("--max-abs-q", type=float, default=None, help="stop when |Q| on a batch passes this")
    s.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out")
    s.add_argument("--clip-actions", action="store_true", help="clip dataset actions into the action space")
    s.set_defaults(fn=cmd_train)

    s = sub.add_parser("evaluate", help="re-evaluate a finished training run")
    s.add_argument("dir")
    s.add_argument("--episodes", type=int, default=100)
    s.add_argument("--num-envs", type=int, default=8)
    s.add_argument("--seed", type=int, default=None, help="default: the run's seed (replays its final evaluation)")
    s.add_argument("--device", default=None)
    s.add_argument("--video", default=None, metavar="FILE", help="also render one episode to FILE (.mp4 or .gif)")
    s.set_defaults(fn=cmd_evaluate)

    s = sub.add_parser("dataset", help="collect or describe a Minari dataset")
    dsub = s.add_subparsers(dest="dataset_command", parser_class=_Parser, metavar="collect|info")
    dsub.required = True
    c = dsub.add_parser("collect", help="collect a dataset with a behaviour policy")
    c.add_argument("env", help="CartPole-v1 or offline_rl/GridWorld-v0")
    c.add_argument("--policy", default="mixed", choices=["mixed", "random", "heuristic"])
    c.add_argument("--random-fraction", type=float, default=0.7)
    c.add_argument("--episodes", type=int, default=100)
    c.add_argument("--id", required=True, help="Minari dataset id to create, e.g. cartpole/mixed-v0")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--minari-path", default=None)
    c.set_defaults(fn=cmd_dataset_collect)
    i = dsub.add_parser("info", help="describe a dataset")
    i.add_argument("id")
    i.add_argument("--minari-path", default=None)
    i.add_argument("--no-download", action="store_true")
    i.set_defaults(fn=cmd_dataset_info)

    if importlib.util.find_spec("offline_rl.sweep") is not None:  # `offline-rl sweep`: its options live with it
        from offline_rl import sweep

        sweep.add_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # only a lesson takes options of its own (e.g. lesson 5's --dataset/--minari-path)
        if args.command != "lesson":
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.lesson_extra = extra
    if args.command == "train" and not args.resume:
        if not args.dataset:
            _fail("train needs --dataset ID (or --resume DIR)")
        if args.steps is None:
            args.steps = 50_000
    from offline_rl.data import DatasetNotFoundError

    try:
        return int(args.fn(args) or 0)
    except DatasetNotFoundError as e:
        _fail(str(e), 1)
    except (ValueError, FileExistsError, FileNotFoundError) as e:
        _fail(str(e), 1)


if __name__ == "__main__":
    sys.exit(main())
