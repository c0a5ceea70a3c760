"""The course's book (offline_rl/course/book.py) against nbconvert's HTML exporter on the same executed lesson.

Issue 28 asks to weigh replacing book.py with nbconvert's HTML exporter plus an index, keeping the book offline.
This script runs one lesson as a notebook (quick budget), builds book.py's page from that run, exports the same
executed notebook with nbconvert's default ("lab") template, and records for each page what a reader of an offline
book depends on: the external URLs it loads (scripts and style sheets, which an offline reader cannot fetch), how
its math is rendered, whether the lesson's claims table and folded harness cells are there, and its size; beside
them the lines of code each route needs in this repository.

    pip install nbconvert            # not a dependency of the package: only this comparison needs it
    python bench/bench_book_nbconvert.py --lesson 0 --json bench/results/book_vs_nbconvert.json
"""

from __future__ import annotations

import argparse
import re
import tempfile
import time
from pathlib import Path

from offline_rl import course
from offline_rl.course import book
from offline_rl.course.notebook import run_lesson_notebook
from offline_rl.utils import versions, write_record

ROOT = Path(__file__).resolve().parent.parent
# what a page makes the browser fetch when it opens: <script src=...> and <link href=...> (not the <a> links a
# reader may follow)
LOADED = re.compile(r"<(?:script|link)\b[^>]*?(?:src|href)=\"(https?://[^\"]+)\"", re.IGNORECASE)


def page_facts(html_text: str) -> dict:
    """What an offline reader of this page depends on, and what it shows."""
    fetched = sorted(set(LOADED.findall(html_text)))
    return {"bytes": len(html_text.encode()),
            "external_urls_loaded": fetched,
            "math": ("MathML (the browser renders it)" if "<math" in html_text else
                     "MathJax from the web" if any("mathjax" in u.lower() for u in fetched) else "none found"),
            "claims_table": "claims" in html_text.lower() and "<table" in html_text.lower()
                            and ("holds" in html_text or "fails" in html_text),
            "harness_folded": "how this is measured" in html_text}


def code_lines(path: Path) -> int:
    """Non-blank lines of a source file."""
    return sum(1 for line in path.read_text().splitlines() if line.strip())


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--lesson", default="0", help="the lesson to build both ways (its quick run)")
    p.add_argument("--json", type=Path, default=None, help="write the record here")
    args = p.parse_args(argv)
    import nbconvert
    from nbconvert import HTMLExporter  # optional: only this comparison needs nbconvert

    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp) / "runs"
        run_dir = course.lesson_results_dir(runs, args.lesson)
        number = next(x.number for x in course.LESSONS if str(x.number) == str(args.lesson))
        res = run_lesson_notebook(number, str(run_dir), quick=True)
        if res["error"]:
            raise SystemExit(f"lesson {args.lesson} failed as a notebook: {res['error']}")
        t0 = time.perf_counter()
        built = book.build_book(Path(tmp) / "book", from_dir=runs, lessons=[number], log=lambda _: None)
        book_seconds = time.perf_counter() - t0
        ours = (Path(tmp) / "book" / book.lesson_page_name(number)).read_text()
        t0 = time.perf_counter()
        theirs, _ = HTMLExporter().from_filename(res["notebook"])
        nbconvert_seconds = time.perf_counter() - t0
    record = {
        "lesson": str(args.lesson), "quick": True,
        "book_py": {**page_facts(ours), "seconds": round(book_seconds, 2), "pages": len(built.pages),
                    "code_lines": code_lines(ROOT / "offline_rl" / "course" / "book.py")},
        "nbconvert_html": {**page_facts(theirs), "seconds": round(nbconvert_seconds, 2),
                           "template": "lab (nbconvert's default)", "nbconvert": nbconvert.__version__,
                           "code_lines_in_this_repository": 0,
                           "still_to_write": "the index, previous/next links, exercise pages, the claims table "
                                             "with the recorded verdicts, machine-path scrubbing, folding of "
                                             "harness cells (a custom template), and a vendored MathJax for "
                                             "offline math"},
        "command": f"python bench/bench_book_nbconvert.py --lesson {args.lesson}",
        "versions": versions(),
    }
    for name in ("book_py", "nbconvert_html"):
        r = record[name]
        print(f"{name:15s} {r['bytes'] / 1e3:8.0f} kB  loads {len(r['external_urls_loaded'])} web files  math: "
              f"{r['math']}  claims table: {r['claims_table']}  harness folded: {r['harness_folded']}")
    if args.json:
        write_record(args.json, record)
        print(f"wrote {args.json}")
    return record


if __name__ == "__main__":
    main()
