"""The learning path: the lessons and exercises in the order to do them, with their measured quick and full times.

The order comes from `course.LESSONS` and `course.EXERCISES` (an exercise right after the lesson that prepares it:
its `after`); the times from the record bench/results/lesson_times.json, which `bench/time_lessons.py` writes
(quick runs measured there, full runs read from the `/usr/bin/time -v` records of bench/results). The README's
table (`markdown`) and `offline-rl lessons` (`text`) are both made here, from that record, so no time is typed in
by hand. Torch-free and fast: it reads one JSON file.
"""

from __future__ import annotations

import json
import textwrap
from dataclasses import dataclass
from pathlib import Path

from offline_rl import course

RECORD = course.REPO_ROOT / "bench" / "results" / "lesson_times.json"
START = "<!-- learning-path:start (bench/time_lessons.py --update-readme writes this) -->"
END = "<!-- learning-path:end -->"

# The lesson each exercise comes after, when `course.Exercise` does not say it itself (its `after` field).
EXERCISE_AFTER = {1: "2", 2: "2", 3: "4"}

# What each step shows, in one line (the lesson's own header says it at length).
SHOWS = {
    "0": "inverse RL by projection and by maximum entropy on a 5x5 grid; what a learned reward says where the data "
         "never went",
    "0b": "behavioral cloning of a CartPole expert from jolted starts; compounding error (a slippery corridor) and "
          "DAgger",
    "1": "naive offline DQN: bootstrapping from its own max sends Q far past any possible return, with and without a "
         "target network, on narrow and broad data",
    "2": "CQL: the logsumexp penalty keeps Q at the data's returns and what that costs against BC; misleading data, "
         "where imitation is wrong",
    "ex1": "write the TD target, the conservative penalty and the Q loss; train naive and conservative Q on the "
           "narrow data, against BC and %BC",
    "ex2": "sweep `cql_alpha` and test the U-shape against the seed spread; the best and the offline-chosen alpha "
           "against BC and %BC",
    "3": ("IQL: V as an expectile of in-data Q, advantage-weighted extraction against the greedy argmax on broad "
          "and narrow data, against BC, %BC, CQL and naive DQN"),
    "3b": "stitching: a chain whose best path no logged episode walked; IQL's expectile against its exact backup, "
          "naive DQN and CQL (the full max), BC, %BC and the DT",
    "4": "the Decision Transformer: returns-to-go, causal attention, a policy told the return you want",
    "ex3": "write the Decision Transformer's four hard parts, each checked on hand-computed tensors; then its return "
           "dial",
    "5": "IQL on the Adroit hand pen (continuous control, D4RL-normalized scores): BC, %BC, IQL and the DT on three "
         "datasets; IQL's beta and tau",
    "6": "which method when: BC, %BC, naive DQN, CQL, IQL and the DT on the same data, along a budget curve",
    "ex4": "write fitted Q evaluation's target: the value of a policy, estimated from a log another policy collected",
    "7": "choosing without the environment: FQE, importance sampling and the proxies a learner tries first, each "
         "scored against the true returns of lesson 6's 225 policies; the DT's 36, along the log's own histories",
}
# What a step needs beyond `pip install -e .` (the notebook and book extras only for those ways of reading).
NEEDS = {
    "5": "the pen data: without `--minari-path DIR` the lesson builds two local stand-in sets once, about 20 CPU s "
         "(docs/training.md; timed here with them already built)",
    "6": "the pen rows are read from `bench/results/pen_datasets.json` (in the repository)",
    "7": "lesson 6's runs (its folder results/lesson_06/runs): the full time is the one after lesson 6; without "
         "them the lesson trains them first, lesson 6's time without the DT",
}


@dataclass(frozen=True)
class Step:
    """One step of the path: a lesson or an exercise."""

    kind: str  # "lesson" or "exercise"
    number: str  # "0", "0b", ..., "6"; an exercise's "1", "2", ...
    title: str

    @property
    def key(self) -> str:
        """The step's name in the record and the tables: "0b" for a lesson, "ex1" for an exercise."""
        return self.number if self.kind == "lesson" else f"ex{self.number}"

    @property
    def label(self) -> str:
        return f"lesson {self.number}" if self.kind == "lesson" else f"exercise {self.number}"


def steps() -> list[Step]:
    """Every lesson in its order, each exercise right after the lesson it comes after."""
    path = []
    for lesson in course.LESSONS:
        path.append(Step("lesson", str(lesson.number), lesson.title))
        for ex in course.EXERCISES:
            after = getattr(ex, "after", None) or EXERCISE_AFTER.get(ex.number)
            if str(after) == str(lesson.number):
                path.append(Step("exercise", str(ex.number), ex.title))
    placed = {s.key for s in path}
    path += [Step("exercise", str(ex.number), ex.title) for ex in course.EXERCISES if f"ex{ex.number}" not in placed]
    return path


PATH = steps()


def load_record(path: Path = RECORD) -> dict:
    """The lesson-times record ({} when it is not there, e.g. an installed package without bench/)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}


def duration(seconds: float) -> str:
    """Seconds as a learner reads them: "9 s", "2 min 36 s" (rounded to the second)."""
    s = int(seconds + 0.5)  # half up (round() would take 10.5 to 10)
    return f"{s} s" if s < 60 else f"{s // 60} min {s % 60} s"


def quick_time(record: dict, key: str) -> str:
    """The measured quick run of step `key`: its wall time, or why there is none; with its CPU seconds when the
    1-minute load around it passed the machine's core count (other jobs shared the cores: the wall time is long)."""
    quick = record.get("quick", {})
    run = quick.get("runs", {}).get(key)
    if run is None:
        return "not measured"
    if run.get("exit_status", 0) != 0:
        return f"failed (exit {run['exit_status']})"
    if max(run["load_1min_before"], run["load_1min_after"]) > quick.get("cores", 1):
        return f"{duration(run['wall_s'])}, loaded ({run['cpu_s']:.0f} CPU s)"
    return duration(run["wall_s"])


def full_time(record: dict, key: str) -> str:
    """The recorded full run of step `key`: wall time and whether the machine was idle; CPU seconds when loaded."""
    run = record.get("full", {}).get(key)
    if run is None:
        return "not recorded"
    if run["conditions"] == "loaded":
        return f"{duration(run['wall_s'])}, loaded ({run['cpu_s']:.0f} CPU s)"
    return f"{duration(run['wall_s'])}, {run['conditions']}"


def _steps_named(keys: list[str]) -> str:
    """Record keys as words: ["1", "0b", "ex2"] -> "lessons 1, 0b; exercise 2"."""
    lessons, exercises = [k for k in keys if not k.startswith("ex")], [k[2:] for k in keys if k.startswith("ex")]
    words = [f"{name}{'s' if len(nums) > 1 else ''} {', '.join(nums)}"
             for name, nums in (("lesson", lessons), ("exercise", exercises)) if nums]
    return "; ".join(words)


def machines(record: dict) -> str:
    """One sentence: where and when the quick and the full times were measured, with the load."""
    quick = record.get("quick", {})
    runs = list(quick.get("runs", {}).values())
    parts = []
    if runs:
        loads = [r[k] for r in runs for k in ("load_1min_before", "load_1min_after")]
        parts.append(f"quick: measured {quick['date']} on {quick['machine']}, one run at a time, one torch thread "
                     f"per process, 1-minute load {min(loads):.1f}-{max(loads):.1f} around the runs (\"loaded\" "
                     f"where it passed the {quick.get('cores', 1)} cores)")
    full = record.get("full", {})
    if full:
        groups: dict[tuple[str, str], list[str]] = {}  # (date, CPU) -> the lessons measured so
        for key, r in full.items():
            groups.setdefault((r.get("date") or "undated", r["cpu"]), []).append(key)
        where = "; ".join(f"{date} on {cpu} ({_steps_named(keys)})" for (date, cpu), keys in sorted(groups.items()))
        parts.append(f"full: from the `/usr/bin/time -v` records in bench/results, 2 cores, one torch thread per "
                     f"process: {where}; \"idle\" or \"loaded\" as each record says (a loaded run shared the "
                     "cores with other jobs: its CPU seconds are the figure to compare)")
    return "; ".join(parts) + "." if parts else "No times recorded yet (run `python bench/time_lessons.py`)."


def markdown(record: dict | None = None) -> str:
    """The README's learning-path table, every time from `record` (default: the shipped record)."""
    record = load_record() if record is None else record
    rows = ["| step | what it shows | quick | full | needs |", "|---|---|---|---|---|"]
    for step in PATH:
        rows.append(f"| {step.label} | {SHOWS.get(step.key, step.title)} | "
                    f"{quick_time(record, step.key)} | {full_time(record, step.key)} | {NEEDS.get(step.key, '-')} |")
    rows += ["", f"Times, wall clock: {machines(record)} From `bench/results/lesson_times.json` "
             "(`python bench/time_lessons.py`)."]
    return "\n".join(rows)


def table(record: dict | None = None) -> tuple[list[str], list[list[str]]]:
    """The path for the terminal: headers, and a row per step (label, title, quick time, full time)."""
    record = load_record() if record is None else record
    return ["step", "title", "quick", "full run"], [
        [step.label, step.title, quick_time(record, step.key), full_time(record, step.key)] for step in PATH]


def text(record: dict | None = None) -> str:
    """`offline-rl lessons`: the path as an aligned table (`course.text_table`), where the times come from, and
    how to run a step."""
    record = load_record() if record is None else record
    return "\n".join([course.text_table(*table(record)), "", textwrap.fill(machines(record), 116),
                      "Run one: offline-rl lesson N [--quick] (an exercise: offline-rl exercise N, then offline-rl "
                      "check N)"])
