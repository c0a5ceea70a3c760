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
from typing import Any, Sequence

from offline_rl import course

COMMANDS = ["lessons", "lesson", "notebook", "book", "exercise", "solution", "check", "train", "evaluate", "dataset"]


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are one line (with what exists) and exit status 2."""

    def error(self, message: str):  # noqa: D401
        sys.stderr.write(f"{self.prog}: error: {message} (commands: {', '.join(COMMANDS)}; see offline-rl --help)\n")
        raise SystemExit(2)


def int_at_least(low: int):
    """An argparse type: a whole number >= `low` (checked while parsing, before anything is written)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {low}, got '{text}'") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    parse.__name__ = f"int >= {low}"
    return parse


def float_in(low: float, high: float | None = None, low_open: bool = False):
    """An argparse type: a finite number in [low, high] (or (low, high] with `low_open`)."""
    import math

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        bad_low = value <= low if low_open else value < low
        if not math.isfinite(value) or bad_low or (high is not None and value > high):
            rng = f"{'(' if low_open else '['}{low:g}, {'inf)' if high is None else f'{high:g}]'}"
            raise argparse.ArgumentTypeError(f"expected a number in {rng}, got '{text}'")
        return value

    parse.__name__ = "number"
    return parse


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
    if getattr(args, "overwrite", False):
        argv.append("--overwrite")
    return argv


class _Tee:
    """Writes to the terminal and keeps a copy (what a lesson printed, for output.txt and the book)."""

    def __init__(self, stream):
        self.stream, self.parts = stream, []

    def write(self, text: str) -> int:
        self.parts.append(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()

    def __getattr__(self, name):
        return getattr(self.stream, name)


def cmd_lesson(args) -> int:
    lesson = _find(course.LESSONS, args.number, "lesson")
    print(f"Lesson {lesson.number}: {lesson.title}\n")
    out = Path(args.out) if args.out else Path("results") / f"lesson_{lesson.number:02d}"
    tee, old_stdout = _Tee(sys.stdout), sys.stdout
    sys.stdout = tee
    try:
        code = _run_script(course.lesson_path(lesson), _lesson_argv(args) + list(getattr(args, "lesson_extra", [])),
                           f"lesson {lesson.number}")
    finally:
        sys.stdout = old_stdout
    if (out / course.LESSON_MARKER).is_file() and (out / course.LESSON_MARKER).read_text().strip() == str(
            lesson.number):  # the folder is the lesson's: keep what it printed beside its results
        (out / "output.txt").write_text("".join(tee.parts))
    return code


def cmd_notebook(args) -> int:
    from offline_rl.course.notebook import write_notebook

    _find(course.LESSONS, args.number, "lesson")
    try:
        path = write_notebook(args.number, args.out, quick=True if args.quick else None, overwrite=args.overwrite)
    except ImportError as e:
        _fail(str(e), 1)
    except FileExistsError as e:
        _fail(str(e))
    print(f"wrote {path} (lesson {args.number}{', QUICK = True' if args.quick else ''}); open it with "
          f"`jupyter notebook {path}` (or `jupyter lab`, VS Code, Colab)")
    return 0


def _lesson_numbers(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        _fail(f"--lessons expects numbers separated by commas, e.g. 0,1,2; got '{text}'")


def cmd_book(args) -> int:
    from offline_rl.course.book import build_book, check_links
    from offline_rl.parallel import default_workers

    numbers = _lesson_numbers(args.lessons)
    if numbers is not None:
        for n in numbers:
            _find(course.LESSONS, n, "lesson")
    if args.from_dir and args.quick:
        _fail("--quick runs the lessons; --from DIR runs nothing (it uses the results in DIR): give one of them")
    try:
        res = build_book(args.out, quick=args.quick, from_dir=args.from_dir, lessons=numbers, seed=args.seed,
                         timeout=args.timeout, workers=min(2, default_workers()), overwrite=args.overwrite)
    except ImportError as e:
        _fail(str(e), 1)
    except FileExistsError as e:
        _fail(str(e))
    broken = check_links(res.out)
    for problem in broken:
        print(f"broken link: {problem}", file=sys.stderr)
    print(f"wrote {len(res.pages)} pages to {res.out}; open {res.out / 'index.html'} in a browser")
    if res.failed:
        print(f"lesson(s) {', '.join(map(str, res.failed))} failed: their pages show the error", file=sys.stderr)
    return 1 if (res.failed or broken) else 0


def cmd_exercise(args, tree: str = "exercises") -> int:
    ex = _find(course.EXERCISES, args.number, "exercise")
    path = course.learner_exercise_path(ex) if tree == "exercises" else course.exercise_path(ex, tree)
    if tree == "exercises":
        print(f"running {_shown(path)}")
    return _run_script(path, _lesson_argv(args), f"{tree[:-1]} {ex.number}")


def _shown(path: Path) -> str:
    """A path as the learner knows it: relative to the current folder when it is inside it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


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
    if args.file:
        path, where = Path(args.file), "given with --file"
    else:
        path = course.learner_exercise_path(ex)
        if (Path.cwd() / "exercises" / ex.file).is_file():  # also when the current folder is the course itself
            where = "the copy in the current folder"
        else:
            where = f"the course's copy: there is no exercises/{ex.file} in the current folder"
    learner = load_module_from(path, f"learner_ex{ex.number}")
    solution = load_module_from(course.exercise_path(ex, "solutions"), f"solution_ex{ex.number}")
    print(f"Checking exercise {ex.number} ({ex.title}) in {_shown(path)} ({where})\n")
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


RUN_ARGS = ("dataset", "minari_path", "preset", "steps", "seed", "eval_every", "eval_episodes", "final_episodes",
            "checkpoint_every", "max_abs_q", "log_every", "batch")


def _resume_args(args) -> tuple[Path, dict]:
    """`train --resume DIR`: the algorithm and every option come from DIR/run.json (only --steps may change)."""
    from offline_rl.utils import read_json

    out = Path(args.resume)
    run_file = out / "run.json"
    if not run_file.exists():
        _fail(f"--resume {out}: no run.json there, so it is not a run folder of `offline-rl train`; start a new run "
              "with --out")
    run = read_json(run_file)
    if args.algo and args.algo != run["algo"]:
        _fail(f"--resume {out} continues a {run['algo']} run: `offline-rl train --resume {out}` reads the algorithm "
              f"from {run_file}, so leave out '{args.algo}'")
    recorded = run["args"]
    for flag, given in (("--set", getattr(args, "set", None)),  # naming the run's own value again is fine
                        ("--preset", args.preset is not None and args.preset != recorded.get("preset")),
                        ("--batch", args.batch is not None and args.batch != recorded.get("batch")),
                        ("--dataset", args.dataset is not None and args.dataset != recorded.get("dataset"))):
        if given:
            _fail(f"{flag} cannot change a run being resumed ({out} keeps the options in {run_file}); only --steps "
                  "may change; start a new run with --out to train differently")
    args.algo = run["algo"]
    steps = args.steps  # --steps with --resume extends the run; the rest is the run's own
    for k in RUN_ARGS:
        setattr(args, k, run["args"][k])
    if steps is not None:
        from offline_rl.training import load_checkpoint

        ckpt = out / "checkpoint.pt"
        done = int(load_checkpoint(ckpt)["step"]) if ckpt.exists() else 0
        if steps < done:
            _fail(f"--steps {steps} is fewer than the {done} steps {out} has already trained; give --steps >= {done}")
        args.steps = steps
    return out, run


def _possible_returns(ds, max_steps: int | None) -> tuple[float, float] | None:
    """What an episode's return can be, if the environment pays what the data's rewards span:
    [T * min(r_min, 0), T * max(r_max, 0)] for episodes of at most T steps ([0, 500] on CartPole)."""
    if not max_steps or len(ds) == 0:
        return None
    r_min, r_max = float(ds.rewards.min()), float(ds.rewards.max())
    return max_steps * min(r_min, 0.0), max_steps * max(r_max, 0.0)


def cmd_train(args) -> int:
    if getattr(args, "seeds", None):  # several seeds: stacked in one process where the algorithm allows
        from offline_rl.sweep import train_seeds

        return train_seeds(args)
    from offline_rl import algos
    from offline_rl.training import TrainingDiverged, TrainingInterrupted, train
    from offline_rl.utils import check_out_dir, configure_threads, get_device, prepare_out_dir, seed_everything

    if args.resume:
        out, run = _resume_args(args)
    else:
        if not args.algo:
            _fail(f"train needs an algorithm ({', '.join(algos.ALGOS)}) and --dataset ID, or --resume DIR")
        if not args.dataset:
            _fail("train needs --dataset ID (or --resume DIR)")
        if args.steps is None:
            args.steps = 50_000
        out = Path(args.out or _default_out(args.algo, args.dataset, args.seed))
    try:  # every check that needs no data comes before anything is written
        algo = algos.get_algo(args.algo)
        device = get_device(args.device)
        check_out_dir(out, overwrite=args.overwrite, resume=bool(args.resume))
        overrides = {} if args.resume else parse_overrides(args.set)
    except (ValueError, FileExistsError) as e:
        _fail(str(e))
    configure_threads()
    seed_everything(args.seed)

    from offline_rl.data import DatasetSpec, EpochSampler, OfflineDataset

    ds = OfflineDataset.from_minari(args.dataset, minari_path=args.minari_path, device=device,
                                    clip_actions=args.clip_actions)
    spec = DatasetSpec.from_dataset(ds)
    if args.resume:  # rebuild exactly the agent that was checkpointed
        agent = algo.make_agent(spec, device=device, dataset=ds, **run["config"])
    else:
        if args.batch:
            overrides = {"batch_size": args.batch, **overrides}
        agent = algo.make_agent(spec, device=device, preset=args.preset, dataset=ds, **overrides)
    sampler = (algo.make_sampler(ds, agent, args.seed) if hasattr(algo, "make_sampler")
               else EpochSampler(ds, agent.config.batch_size, seed=args.seed))
    if getattr(args, "compile", False):  # torch.compile the loss (forward and backward); eager stays the default
        from offline_rl.training import compile_agent

        compile_agent(agent)
    run = run_record(args, agent.config, spec, device)
    from offline_rl.utils import write_json

    prepare_out_dir(out, overwrite=args.overwrite, resume=bool(args.resume))
    write_json(out / "run.json", run)
    print(f"training {args.algo} on {args.dataset} ({len(ds)} transitions, {ds.n_episodes} episodes) for "
          f"{args.steps} steps on {device}; writing to {out}")
    try:
        res = train(agent, sampler, args.steps, out_dir=out, eval_env=spec.make_env, eval_every=args.eval_every,
                    eval_episodes=args.eval_episodes, final_episodes=args.final_episodes, seed=args.seed,
                    log_every=args.log_every, checkpoint_every=args.checkpoint_every, resume=bool(args.resume),
                    max_abs_q=args.max_abs_q, ref_min_score=spec.ref_min_score, ref_max_score=spec.ref_max_score)
    except TrainingInterrupted as e:
        print(f"\ninterrupted: {e}\ncontinue it with: offline-rl train --resume {out}   (the algorithm, dataset "
              f"and options are read from {out / 'run.json'}; add --steps N to change the length)", file=sys.stderr)
        return 130
    except TrainingDiverged as e:
        print(f"\ntraining diverged: {e}", file=sys.stderr)
        return 1
    final = res["final"] or {}
    summary = summary_record(args, agent.config, spec, device, res)
    write_json(out / "summary.json", summary)
    _plot_run(out, res["log"], args.algo, possible=_possible_returns(ds, spec.max_episode_steps),
              final_returns=final.get("returns"), final_step=args.steps)
    msg = f"done: {res['train_steps_per_s']:.0f} train steps/s" if res["train_steps_per_s"] else "done"
    if final:
        msg += (f"; final return {final['return_mean']:.1f} +- {final['return_std']:.1f} "
                f"over {final['episodes']} episodes")
        if final.get("normalized_mean") is not None:
            msg += f" (normalized {final['normalized_mean']:.1f})"
    print(f"{msg}\nsummary: {out / 'summary.json'}")
    return 0


def run_record(args: argparse.Namespace, config, spec, device) -> dict[str, Any]:
    """run.json of a run folder, as `offline-rl train` writes it (what `evaluate` and `--resume` read)."""
    return {"algo": args.algo, "args": {k: getattr(args, k) for k in RUN_ARGS}, "device": str(device),
            "config": dataclasses.asdict(config), "spec": dataclasses.asdict(spec)}


def summary_record(args: argparse.Namespace, config, spec, device, res: dict[str, Any]) -> dict[str, Any]:
    """summary.json of a run folder, as `offline-rl train` writes it."""
    from offline_rl.utils import versions

    final = res["final"] or {}
    run = run_record(args, config, spec, device)
    return {
        "algo": args.algo, "dataset": args.dataset, "seed": args.seed, "device": run["device"],
        "steps": args.steps, "config": run["config"], "run_args": run["args"],
        "train_steps_per_s": res["train_steps_per_s"], "train_seconds": res["train_seconds"],
        "final_return_mean": final.get("return_mean"), "final_return_std": final.get("return_std"),
        "final_normalized_score": final.get("normalized_mean"), "final_normalized_std": final.get("normalized_std"),
        "final_returns": final.get("returns"), "final_episodes": final.get("episodes"),
        "eval_episodes_per_s": final.get("episodes_per_s"), "eval_steps_per_s": final.get("steps_per_s"),
        "max_episode_steps": spec.max_episode_steps, "curves": res["log"], "versions": versions(),
    }


def _plot_run(out: Path, log: dict, title: str, possible: tuple[float, float] | None = None,
              final_returns: Sequence[float] | None = None, final_step: int | None = None) -> Path:
    """training_curves.png: one panel per loss (each on a scale where it is readable) and the evaluation
    return, its +- std band clipped to `possible` (what a return can be), the final episodes as points."""
    import numpy as np

    from offline_rl import plotting

    loss_keys = [k for k in log["metrics"] if k.startswith("loss")] or list(log["metrics"])[:1]
    has_eval = bool(log["eval_steps"]) or bool(final_returns)
    n = len(loss_keys) + (1 if has_eval else 0)
    fig, axes = plotting.new_figure(ncols=max(n, 1), width=4.2)
    axes = np.atleast_1d(axes)
    for ax, k in zip(axes, loss_keys):
        ax.plot(log["steps"], log["metrics"][k], color="C0")
        plotting.readable_loss_scale(ax, log["metrics"][k])
        ax.set_xlabel("training step")
        ax.set_ylabel(k)
        ax.set_title(f"{title}: {k}")
        ax.grid(alpha=0.3)
    if has_eval:
        ax = axes[len(loss_keys)]
        if log["eval_steps"]:
            m, s = np.array(log["eval_return_mean"]), np.array(log["eval_return_std"])
            lo, hi = (m - s, m + s) if possible is None else (np.clip(m - s, *possible), np.clip(m + s, *possible))
            ax.plot(log["eval_steps"], m, marker="o", ms=3, color="C1", label="mean over evaluation episodes")
            band = "+- std" + ("" if possible is None else f", clipped to [{possible[0]:g}, {possible[1]:g}]")
            ax.fill_between(log["eval_steps"], lo, hi, color="C1", alpha=0.2, label=band)
        if final_returns:
            x = final_step if final_step is not None else (log["steps"][-1] if log["steps"] else 0)
            ax.scatter(np.full(len(final_returns), x), final_returns, s=8, color="k", alpha=0.5, zorder=3,
                       label=f"final evaluation: {len(final_returns)} episodes")
        ax.set_xlabel("training step")
        ax.set_ylabel("episode return")
        ax.set_title(f"{title}: evaluation return")
        ax.grid(alpha=0.3)
        plotting.legend(ax, fontsize=7)
    return plotting.save(fig, out / "training_curves.png")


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

    if args.video:  # before the evaluation, not after it
        from offline_rl.video import check_video_path

        try:
            check_video_path(args.video)
        except ValueError as e:
            _fail(f"--video: {e}")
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
        sp.add_argument("--seed", type=int_at_least(0), default=0)
        sp.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
        sp.add_argument("--out", default=None, help="output folder (default results/lesson_NN/)")
        sp.add_argument("--overwrite", action="store_true",
                        help="replace an --out folder that holds something other than this lesson's own results")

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
    s.add_argument("--file", default=None, help="check this file instead of ./exercises/<name>.py (the current "
                                                "folder's, else the course's copy)")
    s.set_defaults(fn=cmd_check)

    s = sub.add_parser("notebook", help="write lesson N as a Jupyter notebook (.ipynb)")
    s.add_argument("number", type=int)
    s.add_argument("--out", default=None, metavar="FILE", help="the .ipynb to write (default NN_name.ipynb here)")
    s.add_argument("--quick", action="store_true", help="write it with QUICK = True (a small budget)")
    s.add_argument("--overwrite", action="store_true", help="replace FILE if it exists")
    s.set_defaults(fn=cmd_notebook)

    s = sub.add_parser("book", help="run every lesson and write the course as static HTML pages")
    s.add_argument("--out", default="results/book", metavar="DIR", help="where to write it (default results/book)")
    s.add_argument("--quick", action="store_true", help="run the lessons with the small budget (seconds each)")
    s.add_argument("--from", dest="from_dir", default=None, metavar="DIR",
                   help="run nothing: use the lessons' earlier results in DIR/lesson_NN/ (e.g. results/)")
    s.add_argument("--lessons", default=None, metavar="N,N", help="only these lessons (default: all written)")
    s.add_argument("--seed", type=int_at_least(0), default=0)
    s.add_argument("--timeout", type=int_at_least(1), default=3600, help="seconds a lesson may run (default 3600)")
    s.add_argument("--overwrite", action="store_true", help="replace DIR if it holds something else")
    s.set_defaults(fn=cmd_book)

    s = sub.add_parser("train", help="train an algorithm on a Minari dataset")
    s.add_argument("algo", nargs="?", default=None,
                   help="naive-dqn, cql, iql, bc or dt (with --resume: read from the run folder)")
    s.add_argument("--dataset", required=False, help="Minari dataset id, e.g. D4RL/pen/human-v2")
    s.add_argument("--minari-path", default=None, help="a folder of Minari datasets (default MINARI_DATASETS_PATH)")
    s.add_argument("--preset", default=None, help="named hyper-parameter preset of the algorithm")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config field, e.g. --set cql_alpha=5 (repeatable; see run.json for the fields)")
    s.add_argument("--steps", type=int_at_least(1), default=None, help="training steps (default 50,000)")
    s.add_argument("--batch", type=int_at_least(1), default=None, help="batch size (default: the algorithm's)")
    s.add_argument("--eval-every", type=int_at_least(0), default=1000, help="0: no evaluation during training")
    s.add_argument("--eval-episodes", type=int_at_least(1), default=20)
    s.add_argument("--final-episodes", type=int_at_least(0), default=100, help="0: no final evaluation")
    s.add_argument("--seed", type=int_at_least(0), default=0)
    s.add_argument("--seeds", default=None, metavar="0,1,2,3|0-3",
                   help="several seeds: trained stacked in one process where the algorithm allows (naive-dqn, cql, "
                        "iql, bc without dropout), else one after another; writes OUT/seed_N/ and OUT/summary.json")
    s.add_argument("--compile", action="store_true",
                   help="torch.compile the training step's loss (forward and backward); the first steps pay tens "
                        "of seconds of compilation")
    s.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    s.add_argument("--out", default=None, help="run folder (default runs/<algo>_<dataset>_seed<seed>)")
    s.add_argument("--log-every", type=int_at_least(1), default=100)
    s.add_argument("--checkpoint-every", type=int_at_least(0), default=5000, help="0: only at the end")
    s.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the run in DIR from its checkpoint (algorithm and options from DIR/run.json)")
    s.add_argument("--max-abs-q", type=float_in(0, low_open=True), default=None,
                   help="stop when |Q| on a batch passes this")
    s.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out")
    s.add_argument("--clip-actions", action="store_true", help="clip dataset actions into the action space")
    s.set_defaults(fn=cmd_train)

    s = sub.add_parser("evaluate", help="re-evaluate a finished training run")
    s.add_argument("dir")
    s.add_argument("--episodes", type=int_at_least(1), default=100)
    s.add_argument("--num-envs", type=int_at_least(1), default=8)
    s.add_argument("--seed", type=int_at_least(0), default=None,
                   help="default: the run's seed (replays its final evaluation)")
    s.add_argument("--device", default=None)
    s.add_argument("--video", default=None, metavar="FILE", help="also render one episode to FILE (.mp4 or .gif)")
    s.set_defaults(fn=cmd_evaluate)

    s = sub.add_parser("dataset", help="collect or describe a Minari dataset")
    dsub = s.add_subparsers(dest="dataset_command", parser_class=_Parser, metavar="collect|info")
    dsub.required = True
    c = dsub.add_parser("collect", help="collect a dataset with a behaviour policy")
    c.add_argument("env", help="CartPole-v1 or offline_rl/GridWorld-v0")
    c.add_argument("--policy", default="mixed", choices=["mixed", "random", "heuristic"])
    c.add_argument("--random-fraction", type=float_in(0, 1), default=0.7)
    c.add_argument("--episodes", type=int_at_least(1), default=100)
    c.add_argument("--id", required=True, help="Minari dataset id to create, e.g. cartpole/mixed-v0")
    c.add_argument("--seed", type=int_at_least(0), default=0)
    c.add_argument("--minari-path", default=None, help="a folder of Minari datasets (default MINARI_DATASETS_PATH)")
    c.set_defaults(fn=cmd_dataset_collect)
    i = dsub.add_parser("info", help="describe a dataset")
    i.add_argument("id")
    i.add_argument("--minari-path", default=None, help="a folder of Minari datasets (default MINARI_DATASETS_PATH)")
    i.add_argument("--no-download", action="store_true")
    i.set_defaults(fn=cmd_dataset_info)

    if importlib.util.find_spec("offline_rl.sweep") is not None:  # `offline-rl sweep`: its options live with it
        from offline_rl import sweep

        sweep.add_parser(sub)
    COMMANDS[:] = list(sub.choices)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # only a lesson takes options of its own (e.g. lesson 5's --dataset/--minari-path)
        if args.command != "lesson":
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.lesson_extra = extra
    from offline_rl.data import DatasetNotFoundError

    try:
        return int(args.fn(args) or 0)
    except DatasetNotFoundError as e:
        _fail(str(e), 1)
    except (ValueError, FileExistsError, FileNotFoundError) as e:
        _fail(str(e), 1)


if __name__ == "__main__":
    sys.exit(main())
