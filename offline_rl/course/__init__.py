"""The course: lessons, exercises and their checks, and what a lesson needs to report its claims.

A lesson is a `# %%` cell script in `lessons/`. It reads its options with `lesson_args()`, so the same
file runs as `python lessons/NN_name.py --quick`, as `offline-rl lesson N --quick`, and in Jupyter.
It reports through a `LessonReport`: numbers, and a claim {name: true|false} for each statement it
makes, written to `OUT/summary.json`.
"""

from __future__ import annotations

import argparse
import html
import inspect
import json
import os
import shlex
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from offline_rl.arguments import DefaultsHelpFormatter
from offline_rl.course.lesson_options import add_common_options
from offline_rl.utils import (
    StrictParser,
    configure_threads,
    did_you_mean,
    get_device,
    in_notebook,
    prepare_out_dir,
    seed_everything,
    versions,
    write_record,
)

if TYPE_CHECKING:  # claims imports NumPy, which `offline-rl --help` does not need
    from offline_rl.course.claims import Verdict

REPO_ROOT = Path(__file__).resolve().parent.parent.parent


@dataclass(frozen=True)
class Lesson:
    number: int | str  # 0-6, or "0b": the second part of the recap
    file: str
    title: str
    own_options: bool = False  # the lesson passes options of its own to `lesson_args(options=...)`
    record: str = ""  # the summary.json of its recorded full run, in bench/results (a quick run shows it beside)

    @property
    def slug(self) -> str:
        return lesson_slug(self.number)

    def recorded_claims(self) -> dict[str, str] | None:
        """The verdicts ("holds", "fails", "not resolved") of the claims of the lesson's recorded full run
        (bench/results/<record>), or None without one. A record older than three verdicts has true/false."""
        path = REPO_ROOT / "bench" / "results" / self.record
        if not self.record or not path.is_file():
            return None
        summary = json.loads(path.read_text())
        return {str(k): (summary.get("verdicts") or {}).get(k) or ("holds" if v else "fails")
                for k, v in (summary.get("claims") or {}).items()}


def lesson_number(text: str) -> int | str:
    """A lesson number as typed: "3" -> 3, "0b" -> "0b" (whether such a lesson exists is `find_lesson`'s to say)."""
    text = str(text).strip().lower()
    return int(text) if text.isdigit() else text


def lesson_slug(number: int | str) -> str:
    """The lesson's part of folder and page names: 0 -> "00", 6 -> "06", "0b" -> "00b"."""
    text = str(number)
    digits = text[:len(text) - len(text.lstrip("0123456789"))] or "0"
    return f"{int(digits):02d}{text[len(digits):]}"


def find_lesson(number: int | str) -> "Lesson | None":
    return next((x for x in LESSONS if str(x.number) == str(lesson_number(str(number)))), None)


@dataclass(frozen=True)
class Exercise:
    number: int
    file: str
    title: str
    check: str  # module with `check(exercise_module, solution_module) -> CheckResult`
    after: str = ""  # the lesson it follows: that lesson ends with "Now try exercise N", the book places it after it


LESSONS = [
    Lesson(0, "00_recap_irl.py", "Recap I: inverse RL by projection and by maximum entropy, and its blind spot",
           record="lesson_00_summary.json"),
    Lesson("0b", "00b_recap_bc.py", "Recap II: behavioral cloning, compounding error and DAgger",
           record="lesson_00b_summary.json"),
    Lesson(1, "01_distribution_shift.py", "Distribution shift: naive offline DQN overestimates and fails",
           record="lesson_01_summary.json"),
    Lesson(2, "02_cql.py", "Conservative Q-learning: the penalty that grounds Q, and what it costs",
           record="lesson_02_summary.json"),
    Lesson(3, "03_iql.py", "Implicit Q-learning: expectiles, never querying unseen actions",
           record="lesson3_full_summary.json"),
    Lesson("3b", "03b_stitching.py", "Where the expectile matters: stitching a path no episode walked",
           record="lesson3b_full_summary.json"),
    Lesson(4, "04_decision_transformer.py", "The Decision Transformer: RL as sequence modelling",
           record="lesson4_full_summary.json"),
    Lesson(5, "05_iql_adroit_pen.py", "IQL on the Adroit hand pen (continuous control, Minari)", own_options=True,
           record="lesson5_full_summary.json"),
    Lesson(6, "06_which_method.py", "Which method when: BC, %BC, naive DQN, CQL, IQL and DT on the same data",
           own_options=True, record="lesson6_full_summary.json"),
    Lesson(7, "07_choosing_without_env.py", "Choosing without the environment: off-policy evaluation, scored",
           own_options=True, record="lesson7_full_summary.json"),
]

EXERCISES = [
    Exercise(1, "ex1_naive_vs_conservative.py", "Naive fails, conservative saves it", "offline_rl.course.checks.ex1",
             after="2"),
    Exercise(2, "ex2_cql_alpha_sweep.py", "The cql_alpha sweep and its U-shape", "offline_rl.course.checks.ex2",
             after="2"),
    Exercise(3, "ex3_return_dial.py", "The Decision Transformer's return dial", "offline_rl.course.checks.ex3",
             after="4"),
    Exercise(4, "ex4_fqe_target.py", "FQE's target: a policy's value from another policy's log",
             "offline_rl.course.checks.ex4", after="6"),
]


def lesson_path(lesson: Lesson) -> Path:
    return REPO_ROOT / "lessons" / lesson.file


def exercise_path(ex: Exercise, tree: str = "exercises") -> Path:
    """The package checkout's copy of an exercise (or of its solution, with tree="solutions")."""
    return REPO_ROOT / tree / ex.file


def learner_exercise_path(ex: Exercise) -> Path:
    """The learner's exercise file: `./exercises/<file>` in the current folder when it is there (a clone of the
    course you work in), else the copy beside the installed package."""
    local = Path.cwd() / "exercises" / ex.file
    return local if local.is_file() else exercise_path(ex)


@dataclass
class LessonArgs:
    number: int
    quick: bool
    seed: int
    device: str
    out: Path
    options: argparse.Namespace | None = None  # every option parsed, the lesson's own (`lesson_args(options=)`) too

    @property
    def torch_device(self):
        return get_device(self.device)


LESSON_ARGS_ENV = "OFFLINE_RL_LESSON_ARGS"  # a kernel's lesson options, e.g. "--seed 1 --out DIR" (no command line)
LESSON_MARKER = ".offline-rl-lesson"  # written into a lesson's output folder: "this folder is lesson N's"


def _describe_folder(out: Path) -> str:
    files = sorted(p.name for p in out.iterdir())
    if "run.json" in files:
        what = "a training run (run.json)"
    elif "summary.json" in files:
        try:
            lesson = json.loads((out / "summary.json").read_text()).get("lesson")
            what = f"lesson {lesson}'s results" if lesson is not None else "a summary.json of something else"
        except (ValueError, OSError, AttributeError):
            what = "an unreadable summary.json"
    else:
        what = f"{len(files)} file(s) of something else ({', '.join(files[:3])}{', ...' if len(files) > 3 else ''})"
    return what


def _holds_lesson(out: Path, number: int | str) -> bool:
    marker = out / LESSON_MARKER
    if marker.is_file() and marker.read_text().strip() == str(number):
        return True
    try:
        return str(json.loads((out / "summary.json").read_text()).get("lesson")) == str(number)
    except (ValueError, OSError, AttributeError):
        return False


def lesson_out_dir(number: int | str, quick: bool, root: Path | str = "results") -> Path:
    """A lesson's default output folder: `root/lesson_NN/` for a full run, `root/lesson_NN_quick/` for a quick
    one, so that a quick look never replaces a full run's results (lesson 6's take 12 minutes)."""
    return Path(root) / f"lesson_{lesson_slug(number)}{'_quick' if quick else ''}"


def lesson_results_dir(root: Path | str, number: int | str) -> Path:
    """Where `root` (e.g. results/, for `offline-rl book --from`) holds lesson `number`'s results: its full
    run's folder, else its quick run's when only that one exists."""
    full, quick = lesson_out_dir(number, False, root), lesson_out_dir(number, True, root)
    return quick if not full.is_dir() and quick.is_dir() else full


def _full_run_in(out: Path) -> str | None:
    """'the full run of <date>' when `out` holds a lesson's full-run summary.json (quick: false), else None."""
    summary = out / "summary.json"
    try:
        if json.loads(summary.read_text()).get("quick") is False:
            return f"the full run of {time.strftime('%Y-%m-%d %H:%M', time.localtime(summary.stat().st_mtime))}"
    except (ValueError, OSError, AttributeError):
        pass
    return None


def claim_lesson_folder(out: Path, number: int | str, overwrite: bool = False, quick: bool = False) -> Path:
    """Make `out` lesson `number`'s output folder, by the same no-overwrite rule as `offline-rl train`.

    The rule: a lesson writes into a new or empty folder, or one that already holds *its own* earlier
    results (a summary.json or marker of the same lesson number; its files are then replaced), except that a
    `quick` run does not replace a full run's results. Any other folder (a training run, another lesson's
    results, your files, a full run when `quick`) is refused unless `overwrite`, which deletes it first and
    says what it deleted. Raises FileExistsError with the rule and the way out.
    """
    out = Path(out)
    if out.is_dir() and any(out.iterdir()):
        own = _holds_lesson(out, number)
        full_run = _full_run_in(out) if own and quick else None
        if not own and not overwrite:
            raise FileExistsError(
                f"lesson {number} will not write into {out}: it holds {_describe_folder(out)}. A lesson writes only "
                f"into a new or empty folder, or one holding its own earlier results; pass --overwrite to delete "
                f"{out} first, or choose another --out")
        if full_run and not overwrite:
            raise FileExistsError(
                f"lesson {number} --quick will not replace {full_run} in {out}: quick runs go to "
                f"{lesson_out_dir(number, True)}/ when --out is left out; pass --overwrite to replace the full run, "
                "or choose another --out")
        if not own or full_run:
            print(f"replacing {full_run or _describe_folder(out)} in {out}: deleting it first")
            prepare_out_dir(out, overwrite=True)
    elif out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file, not a folder; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    (out / LESSON_MARKER).write_text(f"{number}\n")
    return out


def lesson_args(number: int | str, argv: list[str] | None = None, quick: bool = False,
                options: argparse.ArgumentParser | None = None, first_cell: str = "") -> LessonArgs:
    """Parse the lesson's options; an unknown one is an error ("no option --quik; did you mean --quick?"),
    exit status 2, before the output folder is made.

    `quick` is the lesson's `QUICK = ...` line (what a notebook user edits); `--quick` on the command line
    turns it on too. `first_cell`: the lesson's `ARGS = "..."` line, any of its options written as on the
    command line, read before the command line's (which wins where both give one). `options`: a parser
    (made with `add_help=False`) of the lesson's own options, parsed with the common ones; their values are in
    the result's `options`. In a kernel the command line is the
    kernel's, so it is ignored; options can then come from the environment variable OFFLINE_RL_LESSON_ARGS
    (e.g. "--out DIR --seed 1"; `offline-rl book` uses it), where an unknown option raises ValueError. The
    output folder (default `lesson_out_dir`: results/lesson_NN/, quick runs results/lesson_NN_quick/) follows
    `claim_lesson_folder`'s no-overwrite rule (`--overwrite`). The options are declared in
    `course.lesson_options`, which `offline-rl lesson N --help` prints.
    """
    p = StrictParser(prog=f"lesson {number}", description=f"lesson {number}",
                     parents=[options] if options is not None else [], formatter_class=DefaultsHelpFormatter)
    add_common_options(p, f"lesson_{lesson_slug(number)}")  # --quick --seed --device --out --overwrite
    if argv is None:
        argv = shlex.split(os.environ.get(LESSON_ARGS_ENV, "")) if in_notebook() else sys.argv[1:]
    argv = shlex.split(first_cell) + list(argv)
    if in_notebook():  # a kernel must not exit: an error the cell shows
        a, extra = p.parse_known_args(argv)
        if extra:
            raise ValueError(f"{LESSON_ARGS_ENV}: no option {extra[0]}{did_you_mean(extra[0], p.option_names())}")
    else:
        a = p.parse_args(argv)
    a.quick = bool(a.quick or quick)
    out = Path(a.out) if a.out else lesson_out_dir(number, a.quick)
    try:
        claim_lesson_folder(out, number, overwrite=a.overwrite, quick=a.quick)
    except FileExistsError as e:
        if in_notebook():
            raise
        p.error(str(e))  # "lesson N: error: ...", exit status 2
    configure_threads()
    seed_everything(a.seed)
    get_device(a.device)  # fail early with a clear message when cuda is asked for and absent
    return LessonArgs(number=number, quick=a.quick, seed=a.seed, device=a.device, out=out, options=a)


def record_path(option: str, default: Path, quick: bool) -> Path | None:
    """The bench record a lesson option names (lessons 5 and 6 read multi-seed tables from bench/results/): a
    file; "auto": `default` when it exists and the run is not quick (a quick run reads none); "none": none."""
    if option == "none":
        return None
    if option == "auto":
        return default if not quick and default.exists() else None
    return Path(option)


def show_source(*objects: Any) -> str:
    """Print the source code of functions, methods or classes, each headed by its file and line numbers.

    Lessons call it to show the code they run (`show_source(CQLAgent.loss, cql_penalty)`): what is printed
    is what is executed, read from the package's files at the moment the lesson runs.
    """
    parts = []
    for obj in objects:
        target = inspect.unwrap(obj)
        lines, start = inspect.getsourcelines(target)
        path = Path(inspect.getsourcefile(target)).resolve()
        try:
            shown = path.relative_to(REPO_ROOT)
        except ValueError:  # an installed (non-editable) package: show the path inside it
            shown = Path(*path.parts[path.parts.index("offline_rl"):]) if "offline_rl" in path.parts else path
        name = getattr(target, "__qualname__", getattr(target, "__name__", repr(target)))
        header = f"# {name}: {shown.as_posix()}, lines {start}-{start + len(lines) - 1}"
        parts.append(header + "\n" + textwrap.dedent("".join(lines)).rstrip())
    text = SourceText("\n\n".join(parts))
    print(text)
    return text


class SourceText(str):
    """The text `show_source` printed. A notebook does not echo it a second time as the cell's value."""

    def _ipython_display_(self) -> None:
        pass


def markdown_table(headers: list[str], rows: list[list[Any]]) -> str:
    """A markdown (GitHub) table: `| a | b |` lines under a `|---|---|` rule; `|` inside a cell is escaped."""
    cell = lambda v: str(v).replace("|", "\\|")
    lines = ["| " + " | ".join(cell(h) for h in headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def text_table(headers: list[str], rows: list[list[Any]]) -> str:
    """The same table as plain text for a terminal: columns padded to their widest cell, a rule under the head."""
    cells = [[str(h) for h in headers]] + [[str(v) for v in row] for row in rows]
    widths = [max(len(r[j]) for r in cells if j < len(r)) for j in range(len(headers))]
    line = lambda r: "  ".join(v.ljust(w) for v, w in zip(r, widths)).rstrip()
    return "\n".join([line(cells[0]), "  ".join("-" * w for w in widths)] + [line(r) for r in cells[1:]])


class SavedPath(type(Path())):
    """The path `LessonReport.save` returns: a lesson's last line, which a notebook would echo as `PosixPath(...)`."""

    def _ipython_display_(self) -> None:
        pass


class LessonReport:
    """Collects a lesson's measured numbers and claims; `save()` writes summary.json and prints them."""

    def __init__(self, args: LessonArgs):
        self.args = args
        self.numbers: dict[str, Any] = {}
        self.claims: dict[str, bool] = {}  # name -> the claim holds (true), fails or is not resolved (false)
        self.verdicts: dict[str, str] = {}  # name -> "holds", "fails" or "not resolved" (claims.Verdict)
        self.detectable_gaps: dict[str, float] = {}  # the not-resolved claims: the smallest gap the test could see
        self.claim_details: dict[str, str] = {}
        self.figures: list[str] = []
        self.t0 = time.perf_counter()
        # A quick run's verdicts come from a budget too small for the lesson's findings: each claim is shown
        # beside the recorded full run's verdict, so a quick "holds" never reads as the lesson's result.
        lesson = find_lesson(args.number)
        self.record = lesson.record if (args.quick and lesson is not None) else ""
        self.recorded = lesson.recorded_claims() if self.record else None

    def add(self, name: str, value: Any) -> None:
        self.numbers[name] = value

    def claim(self, name: str, holds: bool | Verdict, detail: str) -> None:
        """Record a statement and the measurement's verdict on it: true/false for a test that decides either way,
        or a `claims.Verdict` (holds, fails, or not resolved with the smallest gap its test could detect). A claim
        that does not hold is printed as such. Returns nothing (a notebook cell ending with a claim echoes no stray
        `True`): read `claims[name]` and `verdicts[name]`."""
        from offline_rl.course import claims  # here: claims imports NumPy, which `offline-rl --help` does not load

        verdict = claims.Verdict.of(holds)
        self.claims[name] = bool(verdict)
        self.verdicts[name] = verdict.outcome
        if verdict.detectable_gap is not None:
            self.detectable_gaps[name] = verdict.detectable_gap
        self.claim_details[name], line = claims.claim_line(name, verdict, detail, self.recorded)
        print(line)

    def demonstration(self, name: str, shown: bool, detail: str, why: str) -> None:
        """Record a result that holds by construction (`why` says what makes it so): it illustrates, it does not
        test, so it is kept apart from the claims (summary.json's numbers["demonstrations"]) and never counted."""
        self.numbers.setdefault("demonstrations", {})[name] = {"shown": bool(shown), "detail": detail, "why": why}
        print(f"  [demonstration] {name}: {detail} ({'shown' if shown else 'NOT shown'}; not a claim: {why})")

    def differs_from_record(self) -> list[str]:
        """The claims of this quick run whose verdict is not the recorded full run's (or that it lacks)."""
        if self.recorded is None:
            return []
        return [name for name, outcome in self.verdicts.items() if self.recorded.get(name) != outcome]

    def figure(self, path: Path | str, look_at: str) -> None:
        """Record a saved figure and print its path, then one line saying what to look at in it."""
        if not look_at.strip():
            raise ValueError(f"say what to look at in {path}: LessonReport.figure(path, look_at='the ... line ...')")
        self.figures.append(str(path))
        print(f"  figure saved: {path}")
        print(f"  look at: {' '.join(look_at.split())}")

    def table(self, headers: list[str], rows: list[list[Any]], title: str | None = None) -> None:
        """Show a table: aligned plain text in a terminal; in a notebook a real table (markdown and HTML), which
        the notebook and the book render as one, with the same plain text for front ends that show only text."""
        plain = text_table(headers, rows)
        if not in_notebook():
            print((f"{title}\n" if title else "") + plain)
            return
        from IPython.display import display  # an optional extra: only in a notebook

        markdown = (f"**{title}**\n\n" if title else "") + markdown_table(headers, rows)
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in headers)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in row) + "</tr>" for row in rows)
        caption = f"<caption>{html.escape(title)}</caption>" if title else ""
        display({"text/plain": (f"{title}\n" if title else "") + plain, "text/markdown": markdown,
                 "text/html": f"<table>{caption}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"},
                raw=True)

    def save(self) -> Path:
        """Write summary.json and print the claims' count; returns its path (a notebook does not echo it)."""
        path = SavedPath(self.args.out / "summary.json")
        against_record = {} if self.recorded is None else {
            "record": f"bench/results/{self.record}",
            "recorded_claims": {name: self.recorded.get(name) for name in self.claims},
            "differs_from_record": self.differs_from_record()}
        write_record(path, {"lesson": self.args.number, "quick": self.args.quick, "seed": self.args.seed,
                            "device": self.args.device, "seconds": time.perf_counter() - self.t0,
                            "numbers": self.numbers, "claims": self.claims, "verdicts": self.verdicts,
                            "detectable_gaps": self.detectable_gaps, "claim_details": self.claim_details,
                            **against_record, "figures": self.figures, "versions": versions()})
        n_ok = sum(self.claims.values())
        n_open = sum(v == "not resolved" for v in self.verdicts.values())
        print(f"\n{n_ok}/{len(self.claims)} claims hold" + (f", {n_open} not resolved" if n_open else "")
              + f"; summary written to {path}")
        if self.recorded is not None:
            print(f"This was a quick run: {len(self.differs_from_record())} of {len(self.claims)} claims come out "
                  f"differently from the recorded full run (bench/results/{self.record}). Its verdicts show the "
                  "pipeline at a small budget, not the lesson's findings: those are the full run's.")
        return path


def call_learner(items: list[tuple[str, bool, str]], name: str, exercise_file: str, fn, *args, **kwargs):
    """Run one of the learner's functions for a check: (result, True), or (None, False) after recording
    a helpful failure in `items` (a stub still raising NotImplementedError, or any error it raised)."""
    try:
        return fn(*args, **kwargs), True
    except NotImplementedError:
        items.append((name, False, "still a stub (raises NotImplementedError): write the part marked "
                                   f"YOUR CODE HERE in exercises/{exercise_file}"))
    except Exception as e:  # noqa: BLE001 - any error in the learner's code becomes a message
        items.append((name, False, f"raised {type(e).__name__}: {e}"))
    return None, False


@dataclass
class CheckResult:
    """The outcome of `offline-rl check N`: each property with whether it held and why."""

    items: list[tuple[str, bool, str]]

    @property
    def ok(self) -> bool:
        return bool(self.items) and all(ok for _, ok, _ in self.items)

    def report(self) -> str:
        lines = [f"  [{'ok' if ok else 'FAIL'}] {name}: {why}" for name, ok, why in self.items]
        lines.append("Your answer holds." if self.ok else "Your answer does not hold yet (see FAIL above).")
        return "\n".join(lines)
