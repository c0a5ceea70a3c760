"""Time every lesson and exercise of the learning path: the quick runs measured here, the full runs read from records.

    python bench/time_lessons.py --minari-path ../shared/data/minari      # measure the quick runs, write the record
    python bench/time_lessons.py --minari-path ../shared/data/minari --update-readme   # ... and the README's table
    python bench/time_lessons.py --no-measure --update-readme    # keep the recorded quick runs, reread the full ones

Each quick run is `offline-rl lesson N --quick` (or `offline-rl solution N --quick` for an exercise: the time the
learner's finished exercise takes) in a fresh temporary folder (`--out`, so no `results/` folder anyone uses is
touched), one after another, with one torch thread per process (OFFLINE_RL_THREADS=1). For each we keep the wall
seconds, the CPU seconds (user + system of the run and every worker process it waited for: `getrusage`'s children)
and the 1-minute load average just before and just after, so a time taken beside other jobs says so. Lesson 5 runs on
the stand-in pen data (`--minari-path`), stored relative to the repository in the record.

The full runs are not rerun here (they take up to 20 minutes each): their times are read from the `/usr/bin/time -v`
records in bench/results (`FULL_RECORDS`), with each record's own words about the machine and its load (idle or
loaded beside another job). Writes bench/results/lesson_times.json; `--update-readme` writes the learning-path table
between its markers in README.md from that record (`offline_rl.course.learning_path`).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_speed import update_readme  # the bench scripts' one marker-block writer

from offline_rl.course import learning_path

ROOT = Path(__file__).resolve().parent.parent
RECORD = ROOT / "bench" / "results" / "lesson_times.json"

# Each step's full-run record: (file in bench/results, the section of it that holds this step, or None for the whole
# file). Lessons 0 and 0b share one file, one "== lesson N" section each.
FULL_RECORDS: dict[str, tuple[str, str | None]] = {
    "0": ("lessons_0_0b_idle_time.txt", "== lesson 0\n"),
    "0b": ("lessons_0_0b_idle_time.txt", "== lesson 0b\n"),
    "1": ("lesson1_idle_time.txt", None),
    "2": ("lesson2_idle_time.txt", None),
    "3": ("lesson3_full_time.txt", None),
    "3b": ("lesson3b_full_time.txt", None),
    "4": ("lesson4_full_time.txt", None),
    "5": ("lesson5_full_time.txt", None),
    "6": ("lesson6_full_time.txt", None),
    "7": ("lesson7_full_time.txt", None),
    "ex1": ("ex1_full_time.txt", None),
    "ex2": ("ex2_full_time.txt", None),
}
# Words of a record's header that say the machine was busy with another job (checked first), or that it was idle.
LOADED_WORDS = ("not idle", "ran beside", "beside it", "shared the")
IDLE_WORDS = ("idle", "nothing else running")


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), its logical core count and torch's kernel level (AVX2, AVX512...)."""
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch  # only here: the record's reader (offline_rl.course.learning_path) stays torch-free

    return f"{name}, {os.cpu_count()} logical cores, {torch.backends.cpu.get_cpu_capability()}"


def quick_commands(minari_path: str | None) -> dict[str, list[str]]:
    """Each step's quick command, as a learner types it (the temporary --out is added when it runs)."""
    commands = {}
    for step in learning_path.PATH:
        kind = "lesson" if step.kind == "lesson" else "solution"
        words = ["offline-rl", kind, step.number, "--quick"]
        if step.number == "5" and step.kind == "lesson" and minari_path:
            words += ["--minari-path", minari_path]
        commands[step.key] = words
    return commands


def time_one(words: list[str], out: Path, log: Path) -> dict:
    """Run `words --out out` once (output to `log`); its wall and CPU seconds and the load around it."""
    env = dict(os.environ, OFFLINE_RL_THREADS="1", MPLBACKEND="Agg")
    argv = [sys.executable, "-m", "offline_rl.cli", *words[1:], "--out", str(out)]
    load_before = os.getloadavg()[0]
    usage_before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    with log.open("w") as f:
        code = subprocess.run(argv, cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT).returncode
    wall = time.perf_counter() - start
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (usage.ru_utime - usage_before.ru_utime) + (usage.ru_stime - usage_before.ru_stime)
    run = {"command": " ".join(words), "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
           "load_1min_before": round(load_before, 2), "load_1min_after": round(os.getloadavg()[0], 2),
           "exit_status": code}
    if code != 0:
        run["output_tail"] = log.read_text()[-2000:]
    return run


def measure_quick(minari_path: str | None, only: list[str] | None) -> dict:
    """Every quick run, one after another, in one temporary folder that is removed afterwards."""
    runs = {}
    with tempfile.TemporaryDirectory(prefix="lesson_times_") as tmp:
        for key, words in quick_commands(minari_path).items():
            if only and key not in only:
                continue
            print(f"{' '.join(words)} ...", end=" ", flush=True)
            runs[key] = time_one(words, Path(tmp) / key, Path(tmp) / f"{key}.log")
            r = runs[key]
            print(f"{r['wall_s']} s wall, {r['cpu_s']} CPU s, load {r['load_1min_before']} -> {r['load_1min_after']}"
                  + ("" if r["exit_status"] == 0 else f"  FAILED (exit {r['exit_status']})"), flush=True)
    return {"date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
            "machine": cpu_model(), "cores": os.cpu_count(), "threads_per_process": 1, "runs": runs}


def parse_time_v(text: str) -> dict:
    """The numbers of one `/usr/bin/time -v` output: wall, user + system seconds, CPU percent, exit status."""
    def field(label: str) -> str:
        m = re.search(rf"^\s*{re.escape(label)}:\s*(.+)$", text, re.MULTILINE)
        if m is None:
            raise ValueError(f"no '{label}' line: not a /usr/bin/time -v output")
        return m.group(1).strip()

    wall_text = field("Elapsed (wall clock) time (h:mm:ss or m:ss)")
    wall = 0.0
    for part in wall_text.split(":"):  # h:mm:ss or m:ss.ss
        wall = wall * 60 + float(part)
    return {"wall_s": round(wall, 2),  # as /usr/bin/time prints it
            "cpu_s": round(float(field("User time (seconds)")) + float(field("System time (seconds)")), 1),
            "cpu_percent": int(field("Percent of CPU this job got").rstrip("%")),
            "exit_status": int(field("Exit status"))}


def conditions(header: str) -> str:
    """"loaded" or "idle" from a record's own words about the machine, "not stated" when it says neither."""
    low = header.lower()
    if any(w in low for w in LOADED_WORDS):
        return "loaded"
    return "idle" if any(w in low for w in IDLE_WORDS) else "not stated"


def cpu_named(header: str) -> str:
    """The CPU a record's header names: the model (AMD EPYC) and its vector level, AVX2 or AVX-512."""
    low = header.lower().replace("avx512", "avx-512")
    model = "AMD EPYC" if "epyc" in low else "a CPU"
    if "avx2" in low or "no avx-512" in low:  # "AVX2, no AVX-512"
        return f"{model} with AVX2"
    if "avx-512" in low:
        return f"{model} with AVX-512"
    return "a CPU the record does not name" if model == "a CPU" else f"{model} (vector level not named)"


def commit_date(path: Path) -> str | None:
    """The date of the last commit that touched `path` (for a record that does not state its own date)."""
    try:
        out = subprocess.run(["git", "log", "-1", "--format=%ad", "--date=short", "--", str(path)], cwd=ROOT,
                             capture_output=True, text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return out or None


def read_full(key: str) -> dict:
    """One step's full run from its record: the numbers, the record's header line, idle or loaded, the date."""
    name, section = FULL_RECORDS[key]
    path = ROOT / "bench" / "results" / name
    text = path.read_text()
    header = text.splitlines()[0].lstrip("# ").strip()
    if section is not None:  # this step's part of a file that holds several
        text = text.split(section, 1)[1].split("\n== ", 1)[0]
    run = parse_time_v(text)
    dated = re.search(r"\d{4}-\d{2}-\d{2}", header)
    run.update({"record": f"bench/results/{name}", "conditions": conditions(header),
                "date": dated.group(0) if dated else commit_date(path),
                "date_from": "the record" if dated else "the commit of the record",
                "cpu": cpu_named(header),
                "header": re.sub(r"/(tmp|work)/\S+", "DIR", header)})  # no machine path in the record
    return run


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--minari-path", default=None, help="the stand-in pen datasets for lesson 5 (a Minari folder)")
    p.add_argument("--only", nargs="+", default=None, metavar="STEP", help="measure only these steps (e.g. 0 ex1)")
    p.add_argument("--no-measure", action="store_true", help="keep the recorded quick runs; reread the full records")
    p.add_argument("--json", default=str(RECORD), help="the record to write")
    p.add_argument("--update-readme", action="store_true", help="write the learning-path table into README.md")
    a = p.parse_args()
    minari = os.path.relpath(Path(a.minari_path).resolve(), ROOT) if a.minari_path else None
    old = json.loads(Path(a.json).read_text()) if Path(a.json).is_file() else {}
    if a.no_measure:
        quick = old.get("quick") or sys.exit("--no-measure: the record has no quick runs yet; measure them first")
    else:
        quick = measure_quick(minari, a.only)
        if a.only and old.get("quick"):  # a partial measurement replaces only its own steps
            quick = {**old["quick"], "runs": {**old["quick"]["runs"], **quick["runs"]}}
    record = {"written_by": "bench/time_lessons.py", "quick": quick,
              "full": {key: read_full(key) for key in FULL_RECORDS}}
    Path(a.json).write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {os.path.relpath(a.json, ROOT)}")
    if a.update_readme:
        update_readme(learning_path.markdown(record), path=ROOT / "README.md", start=learning_path.START,
                      end=learning_path.END)
        print("README.md's learning-path table written from it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
