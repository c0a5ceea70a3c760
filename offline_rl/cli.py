"""`offline-rl`: run lessons, exercises and checks; train, evaluate; collect and describe datasets."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import runpy
import shlex
import sys
import time
from pathlib import Path
from typing import Sequence

from offline_rl import course, runs
from offline_rl.arguments import LOOP_OPTIONS, DefaultsHelpFormatter, add_loop_options, float_in, int_at_least
from offline_rl.config_source import algorithm_modules, help_text
from offline_rl.course import learning_path
from offline_rl.course.lesson_options import OWN_OPTIONS, add_common_options, own_options_help
from offline_rl.runs import RunConfig, RunSetupError, load_run, spec_with_env
from offline_rl.sweep import add_parser as add_sweep_parser
from offline_rl.sweep import parse_seeds, seeds_option
from offline_rl.utils import StrictParser, TeeStream, configure_threads, write_json

# `offline-rl --help`, `train ALGO --help` and a usage error answer before torch (seconds) has loaded: what
# imports torch or matplotlib (training, evaluation, data, algos, collect, video, ope, selection, the course's
# lesson runners) is imported inside the command that uses it.

COMMANDS = ["lessons", "lesson", "notebook", "book", "exercise", "solution", "check", "train", "evaluate", "dataset"]


class _Parser(StrictParser):
    """The CLI's parser: one-line errors with exit status 2, "did you mean" for an unknown option or command,
    and the list of commands where it helps (no command given)."""

    def error(self, message: str):  # noqa: D401
        if "required: COMMAND" in message:
            message += f" (commands: {', '.join(COMMANDS)}; see offline-rl --help)"
        super().error(message)


def _fail(message: str, code: int = 2):
    sys.stderr.write(f"offline-rl: error: {message}\n")
    raise SystemExit(code)


def _numbers(items) -> str:
    return ", ".join(str(x.number) for x in items)


# ---------------------------------------------------------------------- lessons and exercises
def cmd_lessons(_args) -> int:
    """The learning path: lessons and exercises in the order to take them, with their recorded quick and full
    times, in aligned columns ("lesson 0b" as wide as "lesson 0"; `course.learning_path`)."""
    print(learning_path.text())
    return 0


def _find(items, number: int | str, kind: str):
    for x in items:
        if str(x.number) == str(number):
            return x
    _fail(f"there is no {kind} {number}; {kind}s: {_numbers(items)}")


def _run_script(path: Path, argv: Sequence[str], what: str, runner=None) -> int:
    """Run the script at `path` as `__main__` with `argv` (by `runner(path, argv)` if given, else runpy)."""
    if not path.exists():
        _fail(f"{what} file {path} is not in this checkout (install the package with `pip install -e .` from the "
              "repository so lessons/, exercises/ and solutions/ are found)")
    old_argv, old_path = sys.argv, list(sys.path)
    sys.argv = [str(path), *argv]
    sys.path.insert(0, str(path.parent))
    try:
        if runner is not None:
            runner(path, list(argv))
        else:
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


def _lesson_command(args) -> str:
    """The `offline-rl lesson N ...` command that reruns this one (its options, defaults left out)."""
    words = ["offline-rl", "lesson", str(args.number)] + (["--quick"] if args.quick else [])
    words += (["--seed", str(args.seed)] if args.seed else []) + (["--device", args.device] if args.device != "cpu"
                                                                  else [])
    words += (["--out", str(args.out)] if args.out else []) + list(getattr(args, "lesson_extra", []))
    return shlex.join(words)


def cmd_lesson(args) -> int:
    """Run a lesson cell by cell, its prose printed as text before each cell's output (course.terminal)."""
    from offline_rl.course.terminal import interrupted_message, run_lesson

    lesson = _find(course.LESSONS, args.number, "lesson")
    started = time.time()
    out = Path(args.out) if args.out else course.lesson_out_dir(lesson.number, args.quick)
    existed = out.is_dir() and any(p.name != course.LESSON_MARKER for p in out.iterdir())  # for a Ctrl-C's line
    tee, old_stdout = TeeStream(sys.stdout), sys.stdout
    try:  # the lesson's first markdown cell is its title: nothing printed before it
        sys.stdout = tee
        code = _run_script(course.lesson_path(lesson), _lesson_argv(args) + list(getattr(args, "lesson_extra", [])),
                           f"lesson {lesson.number}", runner=run_lesson)
    except KeyboardInterrupt:  # Ctrl-C anywhere (TrainingInterrupted included): one line, no traceback
        sys.stdout = old_stdout
        sys.stderr.write(f"\n{interrupted_message(lesson.number, out, started, _lesson_command(args), existed)}\n")
        return 130
    finally:
        sys.stdout = old_stdout
    if (out / course.LESSON_MARKER).is_file() and (out / course.LESSON_MARKER).read_text().strip() == str(
            lesson.number):  # the folder is the lesson's: keep what it printed beside its results
        (out / "output.txt").write_text(tee.text())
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


def _lesson_numbers(text: str | None) -> list[int | str] | None:
    if text is None:
        return None
    numbers = [course.lesson_number(x) for x in text.replace(" ", "").split(",") if x]
    if not numbers:
        _fail(f"--lessons expects lesson numbers separated by commas, e.g. 0,0b,1; got '{text}'")
    return numbers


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
    checker = importlib.import_module(ex.check)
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
    from offline_rl.collect import HEURISTICS, collect, save_collection

    if args.policy != "random" and args.env not in HEURISTICS:  # before the environment is even made
        _fail(f"--policy {args.policy} follows a heuristic, and there is one only for {', '.join(HEURISTICS)}; "
              f"for {args.env} use --policy random")
    t0 = time.perf_counter()
    c = collect(args.env, episodes=args.episodes, policy=args.policy, random_fraction=args.random_fraction,
                seed=args.seed, wrong_fraction=args.wrong_fraction)
    save_collection(c, args.id, minari_path=args.minari_path,
                    description=f"{args.env}, behaviour policy '{args.policy}' "
                                + (f"(wrong fraction {args.wrong_fraction})" if args.policy == "misleading"
                                   else f"(random fraction {args.random_fraction})") + f", seed {args.seed}")
    r = c.returns
    print(f"collected {len(c.episodes)} episodes ({sum(len(e['rewards']) for e in c.episodes)} steps) of {args.env} "
          f"in {time.perf_counter() - t0:.1f}s; return {r.mean():.1f} +- {r.std():.1f} (min {r.min():.0f}, "
          f"max {r.max():.0f}); {'wrong' if args.policy == 'misleading' else 'random'} actions "
          f"{c.random_mask.mean():.1%}; stored as Minari dataset '{args.id}'")
    return 0


def cmd_dataset_build_pen(args) -> int:
    from offline_rl import pen_standins

    try:
        seconds = pen_standins.build_standins(args.out, args.sets, seed=args.seed)
    except (FileExistsError, ValueError) as e:  # a set already there; an id that is not a stand-in set
        _fail(str(e))
    out = Path(args.out)
    for dataset_id, took in seconds.items():
        print(f"built {dataset_id} ({pen_standins.STANDIN_SETS[dataset_id].episodes} episodes) in {took:.1f}s")
    print(f"wrote {len(seconds)} pen stand-in set(s) into {out} (seed {args.seed}); use them with "
          f"--minari-path {out} (e.g. `offline-rl lesson 5 --minari-path {out}`) or MINARI_DATASETS_PATH={out}")
    return 0


def _number(value) -> str:
    """A number as `dataset info` prints it: integers whole, others to 4 significant digits (117.7, not
    117.67948348515695)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    return str(value) if isinstance(value, int) else f"{value:.4g}"


def dataset_info_lines(ds) -> list[str]:
    """What `offline-rl dataset info` prints: the facts of `describe`, the return distribution, episode lengths,
    action coverage (`OfflineDataset.profile`) and which of lesson 6's cases the returns look like
    (`course.data_case`), with what returns cannot show."""
    from offline_rl.course.data_case import WITHIN_EPISODES, data_case

    info = ds.describe()
    width = max(map(len, info))
    lines = [f"{k:<{width}}  {_number(v)}" for k, v in info.items()]
    if not info.get("env_id"):
        lines.append("no environment is recorded with it: `train` turns evaluation off, `offline-rl select` chooses "
                     "among runs from the log, and `offline-rl evaluate DIR --env ENV_ID` evaluates where you can")
    p = ds.profile()
    quantiles = ", ".join(f"q{round(100 * q)} {_number(v)}" for q, v in p["return_quantiles"].items())
    best, length = p["best_quarter"], p["episode_length"]
    lines += ["", f"returns (undiscounted, per episode): {quantiles}",
              f"best quarter ({best['episodes']} episodes, return >= {_number(best['threshold'])}, "
              f"{best['transition_share']:.0%} of the steps): mean {_number(best['return_mean'])}; the rest: mean "
              f"{_number(best['rest_return_mean']) if best['rest_return_mean'] is not None else '-'}",
              f"episode lengths: min {length['min']}, median {_number(length['median'])}, mean "
              f"{_number(length['mean'])}, max {length['max']}"]
    acts = p["actions"]
    if ds.discrete:
        total = max(sum(acts["counts"]), 1)
        lines.append("actions (count per action): " + ", ".join(f"{a}: {c} ({c / total:.0%})"
                                                                for a, c in enumerate(acts["counts"])))
    else:
        ranges = ", ".join(f"{lo:.3g}..{hi:.3g}" for lo, hi in zip(acts["min"], acts["max"]))
        lines.append(f"actions ({len(acts['min'])} dimensions, min..max of each): {ranges}")
    case = data_case(p, ds.episode_returns().cpu().numpy(), ds.discrete, ds.metadata.get("ref_min_score"),
                     ds.metadata.get("ref_max_score"))
    lines += ["", f"lesson 6's case: {case.name}: {case.reason}", f"  its advice: {case.advice}", WITHIN_EPISODES]
    return lines


def cmd_dataset_info(args) -> int:
    from offline_rl.data import OfflineDataset

    ds = OfflineDataset.from_minari(args.id, minari_path=args.minari_path, download=not args.no_download)
    print("\n".join(dataset_info_lines(ds)))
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


def _run_config(args) -> RunConfig:
    """The RunConfig of `offline-rl train`'s options (no --resume): one-line usage errors for what is missing."""
    if not args.algo:
        _fail(f"train needs an algorithm ({', '.join(algorithm_modules())}) and --dataset ID, or --resume DIR")
    if not args.dataset:
        _fail("train needs --dataset ID (or --resume DIR)")
    try:
        overrides = parse_overrides(args.set)
    except ValueError as e:
        _fail(str(e))
    loop = {name: getattr(args, name) for name in LOOP_OPTIONS}
    loop["steps"] = RunConfig.steps if args.steps is None else args.steps  # (None: "not given", for --resume)
    return RunConfig(algo=args.algo, dataset=args.dataset, out=args.out, seed=args.seed, preset=args.preset,
                     overrides=overrides, batch=args.batch, minari_path=args.minari_path, device=args.device,
                     compile=args.compile, clip_actions=args.clip_actions, overwrite=args.overwrite,
                     holdout=args.holdout, **loop)


def _check_resume(args, run_dir: Path, run: dict) -> None:
    """`train --resume DIR`: the algorithm and every option come from DIR/run.json (only --steps may change, and
    --minari-path: where the data is now)."""
    if args.algo and args.algo != run["algo"]:
        _fail(f"--resume {run_dir} continues a {run['algo']} run: `offline-rl train --resume {run_dir}` reads the "
              f"algorithm from {run_dir / 'run.json'}, so leave out '{args.algo}'")
    recorded = run["args"]
    for flag, given in (("--set", bool(args.set)),  # naming the run's own value again is fine
                        ("--preset", args.preset is not None and args.preset != recorded.get("preset")),
                        ("--batch", args.batch is not None and args.batch != recorded.get("batch")),
                        ("--dataset", args.dataset is not None and args.dataset != recorded.get("dataset"))):
        if given:
            _fail(f"{flag} cannot change a run being resumed ({run_dir} keeps the options in {run_dir / 'run.json'}); "
                  "only --steps may change; start a new run with --out to train differently")
    folder = recorded.get("minari_path")
    if args.minari_path is None and folder and not Path(folder).is_dir():  # the data moved, or another shell
        _fail(f"{run_dir} read {recorded.get('dataset')} from {folder} ({run_dir / 'run.json'}), which is no folder "
              "here: pass --minari-path DIR, the folder of Minari datasets that holds it now")


def cmd_train(args) -> int:
    """`offline-rl train`: parse into `offline_rl.runs` (train_run, resume, train_seeds, resume_seeds)."""
    options = {"device": args.device, "compile": args.compile, "clip_actions": args.clip_actions,
               "tensorboard": args.tensorboard, "minari_path": args.minari_path}  # (a resume's: where the data is now)
    try:
        runs.check_tensorboard(args.tensorboard)
        if args.seeds:  # several seeds: stacked in one process where the algorithm allows
            seeds = parse_seeds(args.seeds)
            if args.resume:
                args.run_dir = args.resume  # the folder a Ctrl-C message names (`interrupted_message`)
                return 0 if runs.resume_seeds(args.resume, seeds, steps=args.steps, **options).ok else 1
            config = _run_config(args)
            args.run_dir = str(runs.seeds_dir(config, seeds))
            return 0 if runs.train_seeds(config, seeds).ok else 1
        if args.resume:
            run_dir = Path(args.resume)
            try:
                run = runs.read_run(run_dir)
            except runs.RunSetupError:
                _fail(f"--resume {run_dir}: no run.json there, so it is not a run folder of `offline-rl train`; "
                      "start a new run with --out")
            _check_resume(args, run_dir, run)
            args.algo, args.run_dir = run["algo"], str(run_dir)
            return 0 if runs.resume(run_dir, steps=args.steps, **options).ok else 1
        config = _run_config(args)
        args.run_dir = str(config.run_dir())
        return 0 if runs.train_run(config).ok else 1
    except runs.RunSetupError as e:
        _fail(str(e))


def episode_lengths(lengths: Sequence[int], cap: int | None) -> str:
    """What the episodes' lengths were: "of 500 steps (the cap)" when all ran the same, else
    "of 62-91 steps (75.3 on average; the cap is 500)"."""
    low, high = int(min(lengths)), int(max(lengths))
    capped = f"the cap is {cap}" if cap else "no cap"
    if low == high:
        return f"of {low} steps" + (" (the cap)" if cap == low else f" ({capped})")
    return f"of {low}-{high} steps ({sum(lengths) / len(lengths):.1f} on average; {capped})"


def cmd_evaluate(args) -> int:
    from offline_rl.evaluation import evaluate
    from offline_rl.training import eval_seed

    if args.video:  # before the evaluation, not after it
        from offline_rl.video import check_video_path

        try:
            check_video_path(args.video)
        except ValueError as e:
            _fail(f"--video: {e}")
    configure_threads()
    try:
        agent, spec, run = load_run(args.dir, args.device)
        if args.env:  # a log made with env=None records none: the user names it
            spec = spec_with_env(spec, args.env)
    except RunSetupError as e:
        _fail(str(e))
    if spec.env_spec_json is None:
        _fail(f"{args.dir}: its dataset records no environment to evaluate in; name one with --env ENV_ID (the "
              "environment the log was recorded in, e.g. --env CartPole-v1)")
    seed = eval_seed(run["args"]["seed"] if args.seed is None else args.seed, run["args"]["steps"] + 1)
    res = evaluate(agent.policy(), spec.make_env, episodes=args.episodes, num_envs=args.num_envs, seed=seed,
                   ref_min_score=spec.ref_min_score, ref_max_score=spec.ref_max_score, progress=True)
    out = res.summary()
    write_json(Path(args.dir) / f"evaluate_{args.episodes}ep.json", out)
    msg = (f"return {res.mean:.2f} +- {res.std:.2f} over {args.episodes} episodes "
           f"{episode_lengths(res.lengths, spec.max_episode_steps)}")
    if res.normalized is not None:
        msg += f"; normalized {res.normalized.mean():.1f}"
    print(msg + f"; {res.episodes_per_s:.1f} episodes/s")
    if args.video:
        from offline_rl.video import record_episode

        path = record_episode(agent.policy(), spec, args.video, seed=seed)
        print(f"video written to {path}")
    return 0


def selection_table(result) -> str:
    """`offline-rl select`'s ranked table (`selection.Selection`), as text for the terminal."""
    headers = ["rank", "run", "algo", "training steps", "FQE value", "95% interval", "final TD loss", "online return"]
    rows = [[r["rank"], r["run"], r["algo"], r["training_steps"], f"{r['value']:.4g}" + ("" if r["possible"] else " !"),
             f"[{r['ci_low']:.4g}, {r['ci_high']:.4g}]" + (" (overlaps #1)" if r["overlaps_best"] else ""),
             f"{r['final_td_loss']:.3g}", "-" if r["online_return"] is None else f"{r['online_return']:.4g}"]
            for r in result.ranked]
    return course.text_table(headers, rows)


def cmd_select(args) -> int:
    """`offline-rl select RUN [RUN ...] --dataset ID`: parse into `offline_rl.selection.select_runs`."""
    from offline_rl.selection import SelectionError, select_runs

    configure_threads()
    try:
        given = {"gamma": args.gamma, "bootstrap": args.bootstrap, "seed": args.seed,
                 **({} if args.fqe_steps is None else {"steps": args.fqe_steps})}
        result = select_runs(args.runs, args.dataset, minari_path=args.minari_path, fqe_overrides=given,
                             all_episodes=args.all_episodes, device=args.device)
    except SelectionError as e:
        _fail(str(e))
    print(f"\n{selection_table(result)}")
    print(f"the log's own policy (its mean discounted return from the initial states): {result.behaviour_value:.4g}")
    for note in result.notes:
        print(f"note: {note}")
    path = result.write(args.out)
    print(f"pick: {result.ranked[0]['run']} (highest FQE estimate); check it online if you can. Written to {path}")
    return 0


# ---------------------------------------------------------------------- parser
class _TrainHelp(argparse.Action):
    """`train --help`; after an algorithm (`train cql --help`) also its config fields with their defaults and
    comments, and its presets, read from the algorithm's source (`offline_rl.config_source`, torch-free)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        parser.print_help()
        algo = getattr(namespace, "algo", None)
        if algo:
            try:
                text = help_text(algo)
            except ValueError as e:
                text = f"{e}\n"
            print("\n" + text, end="")
        parser.exit()


class _LessonHelp(argparse.Action):
    """`lesson --help`; after a lesson number (`lesson 5 --help`) also that lesson's own options and their
    defaults, read from `course.lesson_options` (the lesson is not run, nor torch imported)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        parser.print_help()
        lesson = course.find_lesson(getattr(namespace, "number", None) or "")
        with_own = ", ".join(n for n in OWN_OPTIONS)
        if lesson is None:
            print(f"\nlessons {with_own} have options of their own: offline-rl lesson N --help shows them")
        elif str(lesson.number) in OWN_OPTIONS:
            print("\n" + own_options_help(lesson.number, parser.prog), end="")
        else:
            print(f"\nlesson {lesson.number} has no options of its own (lessons {with_own} have)")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="offline-rl", description=__doc__)
    sub = p.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("lessons", help="list the numbered lessons")
    s.set_defaults(fn=cmd_lessons)

    def run_opts(sp, number_type=int):
        sp.add_argument("number", type=number_type)
        sp.add_argument("--quick", action="store_true", help="a small budget, seconds to a minute")
        sp.add_argument("--seed", type=int_at_least(0), default=0)
        sp.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
        sp.add_argument("--out", default=None, help="output folder (default results/lesson_NN/)")
        sp.add_argument("--overwrite", action="store_true",
                        help="replace an --out folder that holds something other than this lesson's own results")

    s = sub.add_parser("lesson", help="run lesson N (0, 0b, 1, ..., 6)", add_help=False,
                       formatter_class=DefaultsHelpFormatter)
    s.add_argument("-h", "--help", action=_LessonHelp,
                   help="show this help; after N (lesson 5 --help) also lesson N's own options")
    s.add_argument("number", type=course.lesson_number)
    add_common_options(s)  # --quick --seed --device --out --overwrite: as the lesson itself reads them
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
    s.add_argument("number", type=course.lesson_number)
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

    s = sub.add_parser("train", help="train an algorithm on a Minari dataset", add_help=False,
                       formatter_class=DefaultsHelpFormatter)
    s.add_argument("-h", "--help", action=_TrainHelp,
                   help="show this help; after ALGO (train cql --help) also ALGO's config fields and presets")
    s.add_argument("algo", nargs="?", default=None,
                   help="naive-dqn, cql, iql, bc or dt (with --resume: read from the run folder)")
    s.add_argument("--dataset", required=False, help="Minari dataset id, e.g. D4RL/pen/human-v2")
    s.add_argument("--minari-path", default=None, help="a folder of Minari datasets (default MINARI_DATASETS_PATH)")
    s.add_argument("--preset", default=None, help="named hyper-parameter preset of the algorithm")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config field, e.g. --set cql_alpha=5 (repeatable; the fields, their defaults "
                        "and meaning: offline-rl train ALGO --help)")
    add_loop_options(s)  # --steps --batch --eval-every ... --tensorboard (LoopConfig's, shared with sweep)
    s.add_argument("--seed", type=int_at_least(0), default=0)
    s.add_argument("--seeds", type=seeds_option, default=None, metavar="0,1,2,3|0-3",
                   help="several seeds: trained stacked in one process where the algorithm allows (naive-dqn, cql, "
                        "iql, bc without dropout), else one after another; writes OUT/seed_N/ and OUT/summary.json")
    s.add_argument("--compile", action="store_true",
                   help="torch.compile the training step: the whole update (loss, gradient, Adam, Polyak) as one "
                        "graph where the algorithm allows (iql, naive-dqn, cql, bc without grad-clip or weight "
                        "decay), else the loss; with --seeds, the stacked seeds' update as one compiled function; the "
                        "first step pays about a minute of compilation")
    s.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    s.add_argument("--out", default=None, help="run folder (default runs/<algo>_<dataset>_seed<seed>)")
    s.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the run in DIR from its checkpoint (algorithm and options from DIR/run.json)")
    s.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out")
    s.add_argument("--holdout", type=float_in(0, 1), default=0.0, metavar="F",
                   help="hold out the share F of the episodes (drawn with --seed), train on the rest and log the "
                        "agent's own losses on them every --log-every steps (heldout_loss_*); summary.json's "
                        "'holdout' names the lowest of: heldout_loss_td for naive-dqn and cql (the TD error with "
                        "their own target), heldout_loss_q for iql (r + gamma (1 - d) V(s')), heldout_loss_bc for "
                        "bc, heldout_loss_action for dt")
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
    s.add_argument("--env", default=None, metavar="ENV_ID",
                   help="evaluate in this gymnasium environment (for a dataset that records none, e.g. a log made "
                        "with create_dataset_from_buffers(..., env=None))")
    s.set_defaults(fn=cmd_evaluate)

    s = sub.add_parser("select", help="rank trained runs by fitted Q evaluation on a log, without the environment")
    s.add_argument("runs", nargs="+", metavar="RUN", help="run folders of `offline-rl train` (its --out)")
    s.add_argument("--dataset", required=True, help="the Minari dataset id the runs were trained on")
    s.add_argument("--minari-path", default=None, help="a folder of Minari datasets (default MINARI_DATASETS_PATH)")
    s.add_argument("--fqe-steps", type=int_at_least(1), default=None,
                   help="FQE training steps per run (default 5000 for discrete actions: five of its target's time "
                        "constants; 20000 for continuous ones, with layer norm in Q, as measured on the pen)")
    s.add_argument("--gamma", type=float_in(0, 0.999999), default=0.99, help="discount of the estimate (0.99)")
    s.add_argument("--bootstrap", type=int_at_least(0), default=1000,
                   help="bootstrap resamples over episodes for the 95%% interval (0: none)")
    s.add_argument("--seed", type=int_at_least(0), default=0, help="seed of every fit (the same for each run)")
    s.add_argument("--all-episodes", action="store_true",
                   help="fit on every episode, even where the runs held some out (train --holdout)")
    s.add_argument("--out", default="selection.json", metavar="FILE", help="where to write the ranking")
    s.add_argument("--device", default=None, help="cpu or cuda (default cpu)")
    s.set_defaults(fn=cmd_select)

    s = sub.add_parser("dataset", help="collect, describe or build (the pen stand-ins) a Minari dataset")
    dsub = s.add_subparsers(dest="dataset_command", parser_class=_Parser, metavar="collect|info|build-pen")
    dsub.required = True
    c = dsub.add_parser("collect", help="collect a dataset with a behaviour policy")
    c.add_argument("env", help="a gymnasium environment id; the heuristic policies (all but --policy random) "
                               "exist for CartPole-v1 and offline_rl/GridWorld-v0 only")
    c.add_argument("--policy", default="mixed", choices=["mixed", "random", "heuristic", "misleading"],
                   help="mixed: random actions with probability --random-fraction, else the heuristic; misleading "
                        "(CartPole): the heuristic's opposite with probability --wrong-fraction, else the heuristic, "
                        "so imitating the most frequent action is wrong")
    c.add_argument("--random-fraction", type=float_in(0, 1), default=0.7)
    c.add_argument("--wrong-fraction", type=float_in(0, 1), default=0.6, help="--policy misleading: see --policy")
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
    b = dsub.add_parser("build-pen", help="build the local pen stand-in sets (dapg/pen/*) from the DAPG expert")
    b.add_argument("--out", required=True, help="the Minari folder to write them into (then --minari-path OUT)")
    b.add_argument("--sets", nargs="+", default=None, metavar="ID",
                   help="which sets (default all four: dapg/pen/expert-25ep-v0 dapg/pen/expert-250ep-v0 "
                        "dapg/pen/mixed-v0 dapg/pen/switch-v0)")
    b.add_argument("--seed", type=int_at_least(0), default=0, help="the seed every random draw follows from")
    b.set_defaults(fn=cmd_dataset_build_pen)

    add_sweep_parser(sub)  # `offline-rl sweep`: its options live with it
    COMMANDS[:] = list(sub.choices)
    return p


def interrupted_message(args: argparse.Namespace, argv: Sequence[str]) -> str:
    """The one line a Ctrl-C (SIGINT, or SIGTERM in training) leaves: what was saved and the command that goes on.

    Training writes a checkpoint when the signal arrives (`training.StopOnSignal`) and every JSON file
    atomically, so a run folder holds a whole checkpoint and never a half-written summary.json.
    """
    run_dir = getattr(args, "run_dir", None)
    if args.command == "sweep" and run_dir:
        again = ["offline-rl", *argv] + ([] if "--resume" in argv else ["--resume"])
        return (f"interrupted: the finished runs are kept in {run_dir} (the unfinished ones train again); continue "
                f"with: {shlex.join(again)}")
    if args.command != "train" or run_dir is None:
        return f"interrupted: `offline-rl {args.command}` stopped before it finished; nothing to continue"
    out, seeds = Path(run_dir), getattr(args, "seeds", None)
    folders = [out / f"seed_{s}" for s in _seed_list(seeds)] if seeds else [out]
    checkpoints = [f / "checkpoint.pt" for f in folders if (f / "checkpoint.pt").is_file()]
    again = shlex.join(["offline-rl", "train", "--resume", str(out)] + (["--seeds", seeds] if seeds else []))
    if checkpoints:  # (after the last step too: --resume then redoes only the final evaluation and summary)
        from offline_rl.checkpoints import load_checkpoint

        steps = "/".join(str(x) for x in sorted({int(load_checkpoint(c)["step"]) for c in checkpoints}))
        where = (f"checkpoints saved in {out}/seed_N ({len(checkpoints)} of {len(folders)} seeds)" if seeds
                 else f"checkpoint saved in {out}")
        return f"interrupted at step {steps}: {where}; continue with: {again}"
    if any((f / "run.json").is_file() for f in folders):
        return f"interrupted before the first training step: {out} holds no checkpoint yet; start it with: {again}"
    return "interrupted before anything was written: nothing saved"


def _seed_list(text: str) -> list[int]:
    try:
        return parse_seeds(text)
    except ValueError:
        return []


def main(argv: Sequence[str] | None = None) -> int:
    """`offline-rl ...`: the exit status (0 ok, 1 a failed run or check, 2 a usage error, 130 Ctrl-C)."""
    try:
        return _main(argv)
    except BrokenPipeError:  # `offline-rl train cql --help | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at interpreter exit
        return 1


def _main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # only lessons with options of their own (lesson 5's --dataset) take more: `lesson_args` checks them
        lesson = course.find_lesson(getattr(args, "number", "")) if args.command == "lesson" else None
        if args.command != "lesson" or lesson is None or str(lesson.number) not in OWN_OPTIONS:
            parser.chosen_parser(args).reject(extra)
        own = StrictParser(prog="offline-rl lesson", add_help=False, parents=[OWN_OPTIONS[str(lesson.number)]()])
        add_common_options(own)  # (for "did you mean": a typo may be of either kind)
        own.parse_args(extra)  # a bad value (--workers 0) or a typo: one line, exit 2, before the lesson starts
        args.lesson_extra = extra
    from offline_rl.data import DatasetNotFoundError

    try:
        return int(args.fn(args) or 0)
    except KeyboardInterrupt:  # one line, no traceback (a lesson says its own: cmd_lesson)
        sys.stderr.write(f"{interrupted_message(args, argv)}\n")
        return 130
    except DatasetNotFoundError as e:
        _fail(str(e), 1)
    except (ValueError, FileExistsError, FileNotFoundError) as e:
        _fail(str(e), 1)


if __name__ == "__main__":
    sys.exit(main())
