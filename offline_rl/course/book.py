"""The course as a static HTML book that reads offline: `offline-rl book [--quick] [--out DIR] [--from DIR]`.

    offline-rl book --quick                 # run every lesson (small budgets) as a notebook, write results/book/
    offline-rl book --from results          # run nothing: use results/lesson_NN/ of earlier `offline-rl lesson N`
                                            # (or lesson_NN_quick/ of `offline-rl lesson N --quick`)

The book has an index; one page per lesson with its prose, its code, what each cell printed (tables as
tables), its figures and a table of its claims (true or false, with the numbers behind each); and one page per
exercise with its instructions (a docstring or markdown cells) and the functions to write, hints included.
A harness cell (`# %% tags=["harness"]`: claims, records) shows its output with its code folded under "how
this is measured". Every page has previous / next links at its top and bottom. Everything it shows is in its
folder (figures are copied in, no script or font is fetched): open `index.html` in any browser, online or not.
The lessons' `$...$` and `$$...$$` TeX becomes MathML (rendered by the browser itself) when latex2mathml is
installed (the book extra brings it). Paths of the machine that built it (its home, the run folders, temporary
folders) are replaced by neutral names, so the pages are the same wherever they were built.

Running lessons needs the notebook extra (`pip install -e ".[notebook]"`); `--from` needs only
markdown-it-py (which the notebook extra brings too).
"""

from __future__ import annotations

import ast
import base64
import html
import json
import re
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from offline_rl import course
from offline_rl.course.cells import HARNESS_TAG, read_cells
from offline_rl.course.notebook import run_lesson_notebook
from offline_rl.parallel import run_parallel
from offline_rl.utils import prepare_out_dir

BOOK_MARKER = ".offline-rl-book"
ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")

# The page's one script: it marks figures that failed to load (visibly, for a reader) and counts those that
# did in <body data-figures="loaded/total"> (what the headless-browser test reads). Nothing is fetched.
FIGURE_SCRIPT = """<script>
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images), ok = 0;
  imgs.forEach(function (img) {
    if (img.complete && img.naturalWidth > 0) { ok += 1; return; }
    var note = document.createElement("p");
    note.className = "missing";
    note.textContent = "figure missing: " + img.getAttribute("src");
    img.parentNode.insertBefore(note, img.nextSibling);
  });
  document.body.setAttribute("data-figures", ok + "/" + imgs.length);
});
</script>"""

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; line-height: 1.5;
       max-width: 62rem; margin: 0 auto; padding: 1rem 1.5rem 4rem; color: #1d1d1f; background: #fff; }
nav { font-size: 0.9rem; padding: 0.4rem 0; border-bottom: 1px solid #ddd; margin-bottom: 1rem; }
nav a { margin-right: 1rem; }
nav.bottom { border-bottom: none; border-top: 1px solid #ddd; margin: 2rem 0 0; padding-top: 0.6rem; }
details.harness { margin: 0.8rem 0 0.2rem; }
details.harness > summary { cursor: pointer; color: #456; font-size: 0.85rem; }
.out-table { overflow-x: auto; }
h1 { font-size: 1.7rem; } h2 { font-size: 1.3rem; margin-top: 2rem; }
pre { background: #f6f8fa; padding: 0.6rem 0.8rem; overflow-x: auto; border-radius: 4px; font-size: 0.85rem;
      line-height: 1.35; }
pre.out { background: #fff; border-left: 3px solid #9ab; white-space: pre-wrap; }  /* long claim lines wrap */
pre.err { background: #fff4f4; border-left: 3px solid #c33; }
pre.doc { background: #fbfbf5; white-space: pre-wrap; }
code { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; }
.cell-code { margin: 0.8rem 0 0.2rem; }
.figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
table { border-collapse: collapse; margin: 0.8rem 0; font-size: 0.9rem; }
th, td { border: 1px solid #ccc; padding: 0.3rem 0.6rem; text-align: left; vertical-align: top; }
td.true { color: #11663a; font-weight: bold; } td.false { color: #a11; font-weight: bold; }
td.open { color: #8a5a00; font-weight: bold; }  /* a claim not resolved */
.banner { background: #fff8e0; border: 1px solid #e5c96b; padding: 0.5rem 0.8rem; border-radius: 4px; }
.banner.failed { background: #fff0f0; border-color: #d88; }
.missing { color: #a11; font-weight: bold; }
.glance { border: 1px solid #ddd; border-radius: 4px; padding: 0.3rem 0.8rem 0.6rem; margin: 0.8rem 0; }
.glance img.thumb { height: 110px; width: auto; margin: 0 0.4rem 0.2rem 0; border: 1px solid #eee; }
math { font-size: 1.1em; font-family: math, "STIX Two Math", "Latin Modern Math", "Cambria Math", serif; }
div.math.block { margin: 0.6rem 0; overflow-x: auto; }
"""


@dataclass
class LessonPage:
    number: int
    title: str
    file: str
    run_dir: Path | None = None
    notebook: Any = None  # executed nbformat notebook, when there is one
    summary: dict | None = None
    error: str | None = None
    seconds: float | None = None
    figures: list[str] = field(default_factory=list)  # page-relative image paths written


@dataclass
class BookResult:
    out: Path
    pages: list[Path]
    lessons: list[LessonPage]
    failed: list[int]


# ---------------------------------------------------------------------- text: paths, markdown, code
class Scrubber:
    """Replaces this machine's folders in any text with neutral names (longest first)."""

    def __init__(self, pairs: list[tuple[str | Path, str]]):
        seen, items = set(), []
        for old, new in pairs:
            old = str(old).rstrip("/")
            if len(old) > 1 and old not in seen:
                seen.add(old)
                items.append((old, new))
        self.items = sorted(items, key=lambda p: -len(p[0]))

    def __call__(self, text: str) -> str:
        for old, new in self.items:
            text = text.replace(old, new)
        tmp = str(Path(tempfile.gettempdir()).resolve())
        text = re.sub(re.escape(tmp) + r"/[\w.-]+", "<a temporary folder>", text)  # mkdtemp() folders
        # the project machines' stand-in data folder, wherever a lesson's text names it
        text = re.sub(r"(\.\./|/[\w.-]+/)*shared/data/minari", "/path/to/minari-datasets", text)
        return text


def _markdown() -> Callable[[str], str]:
    try:
        from markdown_it import MarkdownIt
    except ImportError:
        raise ImportError('the book needs markdown-it-py: pip install -e ".[notebook]"') from None
    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    try:
        from mdit_py_plugins.dollarmath import dollarmath_plugin

        dollarmath_plugin(md, allow_digits=False, allow_space=False, renderer=_tex_to_html)
    except ImportError:  # no $...$ support: such text stays as it is written
        pass
    return md.render


def _tex_to_html(tex: str, options: dict) -> str:
    """TeX as MathML (the browser renders it, nothing is fetched), or as code when latex2mathml is absent."""
    display = bool(options.get("display_mode"))
    try:
        from latex2mathml.converter import convert

        return convert(tex, display="block" if display else "inline")
    except Exception:  # noqa: BLE001 - not installed, or TeX it cannot convert: show the source
        return f"<code>{html.escape(tex)}</code>"


def _highlighter() -> Callable[[str], str]:
    try:
        from pygments import highlight
        from pygments.formatters import HtmlFormatter
        from pygments.lexers import PythonLexer

        lexer, fmt = PythonLexer(), HtmlFormatter(nowrap=True)
        return lambda code: highlight(code, lexer, fmt)
    except ImportError:
        return html.escape


def _pygments_css() -> str:
    try:
        from pygments.formatters import HtmlFormatter

        return HtmlFormatter(style="default").get_style_defs("pre.code")
    except ImportError:
        return ""


# ---------------------------------------------------------------------- pages
def _page(title: str, body: str, nav: str) -> str:
    return (f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>{html.escape(title)}</title>\n<link rel=\"stylesheet\" href=\"style.css\">\n</head>\n"
            f"<body>\n<nav>{nav}</nav>\n<main>\n{body}\n</main>\n<nav class=\"bottom\">{nav}</nav>\n"
            f"{FIGURE_SCRIPT}\n</body>\n</html>\n")


def lesson_page_name(number: int | str) -> str:
    return f"lesson_{course.lesson_slug(number)}.html"


def exercise_page_name(number: int) -> str:
    return f"exercise_{number}.html"


def _nav(prev: tuple[str, str] | None, nxt: tuple[str, str] | None) -> str:
    parts = ['<a href="index.html">Contents</a>']
    if prev:
        parts.append(f'<a href="{prev[0]}">&larr; {html.escape(prev[1])}</a>')
    if nxt:
        parts.append(f'<a href="{nxt[0]}">{html.escape(nxt[1])} &rarr;</a>')
    return " ".join(parts)


def _claims_table(summary: dict | None, scrub: Scrubber) -> str:
    """The claims of a lesson's run with their verdicts (holds, fails, not resolved); for a quick run, each beside
    the recorded full run's verdict."""
    if not summary or not summary.get("claims"):
        return "<p>No claims were measured (no summary.json of a run).</p>"
    # a summary older than three verdicts has only true/false
    verdicts = summary.get("verdicts") or {k: "holds" if v else "fails" for k, v in summary["claims"].items()}
    recorded = summary.get("recorded_claims")  # a quick run: the full run's verdicts (LessonReport.save)

    def cell(outcome: str | None) -> str:
        if outcome is None:
            return "<td>not in the record</td>"
        css = {"holds": "true", "fails": "false"}.get(outcome, "open")
        return f'<td class="{css}">{html.escape(outcome)}</td>'

    rows = []
    details = summary.get("claim_details", {})
    for name in summary["claims"]:
        full = cell(recorded.get(name)) if recorded is not None else ""
        rows.append(f"<tr><td><code>{html.escape(name)}</code></td>{cell(verdicts.get(name))}{full}"
                    f"<td>{html.escape(scrub(str(details.get(name, ''))))}</td></tr>")
    counts = {o: sum(v == o for v in verdicts.values()) for o in ("holds", "fails", "not resolved")}
    intro = (f"<p>Of {len(summary['claims'])} claims in this run, {counts['holds']} hold, {counts['fails']} fail"
             + (f" and {counts['not resolved']} are not resolved (the seed spread too wide for either answer; "
                "each says the smallest gap its test could detect)" if counts["not resolved"] else "") + ".</p>")
    if recorded is not None:
        n_diff = len(summary.get("differs_from_record", []))
        intro += (f"\n<p>This was a quick run: {n_diff} of {len(summary['claims'])} claims come out differently "
                  f"from the recorded full run (<code>{html.escape(str(summary.get('record', '')))}</code>). The "
                  "column \"full run\" is the lesson's finding; this run's verdicts show the pipeline.</p>")
    head = "<th>claim</th><th>verdict</th>" + ("<th>full run</th>" if recorded is not None else "")
    return (f"{intro}\n<table>\n<tr>{head}<th>the numbers behind it</th></tr>\n" + "\n".join(rows)
            + "\n</table>")


def _image_file(data: str | bytes, dest: Path) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_bytes(base64.b64decode(data) if isinstance(data, str) else data)


def last_frames(text: str) -> str:
    """Printed text as a terminal shows it: a line redrawn with carriage returns (a progress bar) keeps only
    what its last redraw wrote."""
    return "\n".join(line.rsplit("\r", 1)[-1] for line in text.split("\n"))


def _outputs_html(outputs: list, page: LessonPage, out: Path, scrub: Scrubber,
                  md: Callable[[str], str] | None = None) -> str:
    """A code cell's outputs: printed text, figures (copied into the book), tables (a `text/markdown` output, as
    `LessonReport.table` displays, rendered as a real table by `md`), errors."""
    parts = []
    for o in outputs:
        kind = o.get("output_type")
        if kind == "stream":
            text = scrub(ANSI.sub("", last_frames(o.get("text", ""))))
            if text.strip():
                cls = "err" if o.get("name") == "stderr" else "out"
                parts.append(f'<pre class="{cls}">{html.escape(text.rstrip())}</pre>')
        elif kind in ("display_data", "execute_result"):
            data = o.get("data", {})
            if "image/png" in data:
                rel = f"figures/lesson_{course.lesson_slug(page.number)}/figure_{len(page.figures) + 1}.png"
                _image_file(data["image/png"], out / rel)
                page.figures.append(rel)
                parts.append(f'<div class="figure" id="figure-{len(page.figures)}"><img src="{rel}" alt="figure '
                             f'{len(page.figures)} of lesson {page.number}"></div>')
            elif "text/markdown" in data and md is not None:
                parts.append(f'<div class="out-table">{md(scrub(data["text/markdown"]))}</div>')
            elif "text/plain" in data and "application/vnd.jupyter.widget-view+json" not in data:
                parts.append(f'<pre class="out">{html.escape(scrub(data["text/plain"]))}</pre>')
        elif kind == "error":
            tb = scrub(ANSI.sub("", "\n".join(o.get("traceback", [])))) or f"{o.get('ename')}: {o.get('evalue')}"
            parts.append(f'<pre class="err">{html.escape(tb)}</pre>')
    return "\n".join(parts)


def _lesson_body(page: LessonPage, out: Path, scrub: Scrubber, quick: bool | None) -> str:
    md, hl = _markdown(), _highlighter()
    lesson = course.find_lesson(page.number)
    body = [f'<p class="source">Source: <code>lessons/{html.escape(lesson.file)}</code> &middot; run it with '
            f'<code>offline-rl lesson {page.number}</code>, or as a notebook: <code>offline-rl notebook '
            f'{page.number}</code>.</p>']
    summary = page.summary or {}
    if page.error:
        body.append(f'<p class="banner failed">This run of the lesson stopped with an error: '
                    f'{html.escape(scrub(page.error))}. The cells below show where.</p>')
    if summary.get("quick") or (quick and page.notebook is not None):
        body.append('<p class="banner">These results come from a <code>--quick</code> run (small budgets, seconds '
                    'per lesson): they show the pipeline working, not the lesson\'s findings. Build the book from '
                    'full runs for those (<code>offline-rl book</code>, or <code>--from</code> a folder of full '
                    'runs).</p>')
    if page.notebook is not None:  # (kind, source, outputs, is_harness)
        cells = [(c.cell_type, c.source, c.get("outputs", []), HARNESS_TAG in c.get("metadata", {}).get("tags", ()))
                 for c in page.notebook.cells]
        cells = cells[1:] if cells and cells[0][1].startswith("*Lesson ") else cells  # the notebook's header
    else:
        cells = [(c.kind, c.source, [], c.is_harness) for c in read_cells(course.lesson_path(lesson).read_text())]
        if page.run_dir is None:
            body.append('<p class="banner">No results of this lesson were found: the page shows its text and '
                        'code only.</p>')
    header = len(body)
    for k, (kind, src, outputs, harness) in enumerate(cells):
        if kind == "markdown" and k == 0 and src.startswith("# "):  # the lesson's title goes above the notes
            title, _, rest = src.partition("\n")
            body.insert(0, md(scrub(title)))
            header += 1
            body.append(md(scrub(rest)))
        elif kind == "markdown":
            body.append(md(scrub(src)))
        elif kind == "code":
            body.append(_code_html(hl(scrub(src)), harness))
            body.append(_outputs_html(outputs, page, out, scrub, md))
    if page.notebook is not None and page.run_dir is not None:  # what it saved but did not show (an episode GIF)
        shown = {(out / rel).read_bytes() for rel in page.figures}
        extra = [page.run_dir / Path(f).name for f in summary.get("figures", [])]
        extra = [f for f in extra if f.suffix.lower() in FIGURE_SUFFIXES and f.exists() and f.read_bytes() not in shown]
        if extra:
            body.append("<h2>More of what the lesson saved</h2>")
            body.extend(_copy_figures(page, extra, out))
    if page.notebook is None and page.run_dir is not None:  # results without the notebook: figures and log
        log = page.run_dir / "output.txt"
        body.append("<h2>What the run printed</h2>")
        if log.exists():
            body.append(f'<pre class="out">{html.escape(scrub(ANSI.sub("", log.read_text())))}</pre>')
        else:
            body.append(f"<p>Not recorded (<code>offline-rl lesson {page.number}</code> records it in "
                        f"<code>output.txt</code>).</p>")
        body.append("<h2>Figures</h2>")
        files = [page.run_dir / Path(f).name for f in summary.get("figures", [])]
        body.extend(_copy_figures(page, [f for f in files if f.suffix.lower() in FIGURE_SUFFIXES and f.exists()],
                                  out))
    body.append('<h2 id="claims">The claims, measured</h2>')
    body.append(_claims_table(page.summary, scrub))
    if page.seconds is not None:
        body.append(f"<p>This run took {page.seconds:.0f} s.</p>")
    body.insert(header, _glance(page))  # above the lesson's text, now that its figures are known
    return "\n".join(body)


# What the course follows (README and lesson 0 say the same)
COURSE_SOURCE = ("The course follows a newsletter issue, Learn AI #115 (\"Offline RL\"), and the issue before "
                 "it, on inverse RL and behavioral cloning, which lesson 0 recaps.")
FIGURE_SUFFIXES = (".png", ".gif", ".jpg", ".jpeg", ".svg")
HARNESS_SUMMARY = "how this is measured"


def _code_html(highlighted: str, harness: bool) -> str:
    """A code cell's listing; a harness cell's (claims, records) folded away under "how this is measured",
    so the page reads as the lesson while its output below stays in view."""
    listing = f'<pre class="code cell-code"><code>{highlighted}</code></pre>'
    if not harness:
        return listing
    return f'<details class="harness"><summary>{HARNESS_SUMMARY}</summary>\n{listing}\n</details>'


def _copy_figures(page: LessonPage, files: list[Path], out: Path) -> list[str]:
    """Copy a run's figure files into the book; their <div>s."""
    parts = []
    for src in files:
        rel = f"figures/lesson_{course.lesson_slug(page.number)}/{src.name}"
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, out / rel)
        page.figures.append(rel)
        parts.append(f'<div class="figure" id="figure-{len(page.figures)}"><img src="{rel}" '
                     f'alt="{html.escape(src.name)}"></div>')
    return parts


def _glance(page: LessonPage) -> str:
    """The lesson's results at a glance: how many claims hold, and its figures as small links."""
    claims = (page.summary or {}).get("claims") or {}
    held = (f'<a href="#claims">{sum(bool(v) for v in claims.values())} of {len(claims)} claims hold</a>'
            if claims else "no claims measured")
    thumbs = "".join(f'<a href="#figure-{i}"><img class="thumb" src="{rel}" alt="figure {i} (small)"></a>'
                     for i, rel in enumerate(page.figures, 1))
    return f'<div class="glance"><p>At a glance: {held}; {len(page.figures)} figure(s).</p>{thumbs}</div>'


def exercise_stubs(text: str) -> list[str]:
    """The functions a learner writes (those marked YOUR CODE HERE), whole: signature, docstring, the hints in
    their comments and the `raise NotImplementedError` that stands until they are written."""
    tree = ast.parse(text)
    return [ast.get_source_segment(text, node) or "" for node in tree.body
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and "YOUR CODE HERE" in (ast.get_source_segment(text, node) or "")]


def _exercise_body(ex: course.Exercise, scrub: Scrubber) -> str:
    """An exercise's page: its instructions (the module docstring, or its `# %% [markdown]` cells, rendered as
    the lessons' are; a heading of its own becomes the page's title), the functions to write, how to check."""
    hl, md = _highlighter(), _markdown()
    path = course.exercise_path(ex)
    if not path.exists():
        return (f"<p>Exercise {ex.number}'s file {html.escape(str(path))} is not in this install: install the course "
                "with <code>pip install -e .</code> from its repository.</p>")
    text = path.read_text()
    doc = ast.get_docstring(ast.parse(text)) or ""
    parts = [f"<p>Your file: <code>exercises/{html.escape(ex.file)}</code> (a copy of the course's, in the folder "
             f"you work in); the reference answer: <code>solutions/{html.escape(ex.file)}</code>.</p>"]
    for cell in read_cells(text):
        if cell.kind != "markdown":
            continue
        src = cell.source
        if src.startswith("# ") and not any("<h1>" in x for x in parts):  # the exercise's own title
            title, _, src = src.partition("\n")
            parts.insert(0, md(scrub(title)))
        parts.append(f'<div class="instructions">{md(scrub(src))}</div>')
    if doc:
        parts.append(f'<pre class="doc">{html.escape(scrub(doc))}</pre>')
    todo = exercise_stubs(text)
    if todo:
        parts.append("<h2>What you write</h2>")
        parts.extend(f'<pre class="code"><code>{hl(scrub(t))}</code></pre>' for t in todo)
    parts.append("<h2>Run and check</h2>")
    parts.append(f'<pre class="code"><code>offline-rl exercise {ex.number}        # run your exercises/{ex.file}\n'
                 f'offline-rl check {ex.number}           # does your answer hold? (exit 0 yes, 1 no, with the '
                 f'reason)\noffline-rl solution {ex.number}        # run the reference solution</code></pre>')
    return "\n".join(parts)


def reading_order(pages: list[LessonPage]) -> list[LessonPage | course.Exercise]:
    """The book's pages in the order to read them: each exercise right after the lesson it follows (its `after`);
    one whose lesson is not in this book comes at the end."""
    order: list[LessonPage | course.Exercise] = []
    for page in pages:
        order += [page, *(ex for ex in course.EXERCISES if ex.after == str(page.number))]
    return order + [ex for ex in course.EXERCISES if ex not in order]


def _index_body(pages: list[LessonPage], quick: bool, source: str, scrub: Scrubber) -> str:
    parts = ["<p>Offline reinforcement learning (learning a policy from a fixed log of interactions, with no "
             "environment to explore) from small, readable, from-scratch PyTorch code. Each lesson measures the "
             "statements it makes and records them as claims that are true or false; a claim that does not "
             "hold says so, with the numbers.</p>",
             f"<p>{html.escape(COURSE_SOURCE)}</p>"]
    if quick:
        parts.append('<p class="banner">Built from <code>--quick</code> runs (small budgets): the numbers show '
                     'the pipeline, not the lessons\' findings.</p>')
    parts.append(f"<p>{html.escape(scrub(source))}</p>")
    parts.append("<h2>Lessons</h2>\n<table>\n<tr><th>lesson</th><th>claims that hold</th><th>figures</th></tr>")
    for p in pages:
        claims = (p.summary or {}).get("claims") or {}
        held = f"{sum(bool(v) for v in claims.values())} of {len(claims)}" if claims else "not run"
        if p.error:
            held += " (the run failed)"
        parts.append(f'<tr><td><a href="{lesson_page_name(p.number)}">{p.number}. {html.escape(p.title)}</a></td>'
                     f"<td>{held}</td><td>{len(p.figures)}</td></tr>")
        for ex in (x for x in course.EXERCISES if x.after == str(p.number)):  # where the path takes it up
            parts.append(f'<tr><td>&nbsp;&nbsp;Now try <a href="{exercise_page_name(ex.number)}">exercise '
                         f"{ex.number}: {html.escape(ex.title)}</a></td><td colspan=\"2\"><code>offline-rl exercise "
                         f"{ex.number}</code>, <code>offline-rl check {ex.number}</code></td></tr>")
    parts.append("</table>")
    missing = [x for x in course.LESSONS if not course.lesson_path(x).exists()]
    if missing:
        parts.append("<p>Not written yet: " + ", ".join(f"{x.number}. {html.escape(x.title)}" for x in missing)
                     + ".</p>")
    parts.append("<h2>Exercises</h2>\n<ul>")
    for ex in course.EXERCISES:
        parts.append(f'<li><a href="{exercise_page_name(ex.number)}">Exercise {ex.number}: '
                     f"{html.escape(ex.title)}</a>" + (f" (after lesson {ex.after})" if ex.after else "") + "</li>")
    parts.append("</ul>")
    return "\n".join(parts)


# ---------------------------------------------------------------------- building
def _claim_book_folder(out: Path, overwrite: bool) -> None:
    if out.is_dir() and any(out.iterdir()) and not (out / BOOK_MARKER).exists():
        if not overwrite:
            raise FileExistsError(f"{out} holds something other than an earlier book; pass --overwrite to delete it "
                                  "first, or choose another --out")
        prepare_out_dir(out, overwrite=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / BOOK_MARKER).write_text("offline-rl book\n")
    for old in list(out.glob("*.html")) + [out / "figures"]:  # an earlier book's pages; runs/ stays
        if old.is_dir():
            shutil.rmtree(old)
        elif old.exists():
            old.unlink()


def _read_run(page: LessonPage, run_dir: Path) -> None:
    if not run_dir.is_dir():
        return
    page.run_dir = run_dir
    summary = run_dir / "summary.json"
    if summary.exists():
        try:
            page.summary = json.loads(summary.read_text())
        except ValueError:
            page.error = f"{summary.name} is not valid JSON"
        if page.summary and str(page.summary.get("lesson")) not in ("None", str(page.number)):
            page.error = f"{run_dir.name}/summary.json is lesson {page.summary.get('lesson')}'s, not this one's"
            page.summary = None
    nb_path = run_dir / "lesson.ipynb"
    if nb_path.exists():
        import nbformat  # the book extra (pip install -e ".[book]"), like markdown-it-py and pygments

        page.notebook = nbformat.read(str(nb_path), as_version=4)
    if page.summary and page.seconds is None:
        page.seconds = page.summary.get("seconds")


def build_book(out: str | Path = "results/book", quick: bool = False, from_dir: str | Path | None = None,
               lessons: list[int] | None = None, seed: int = 0, timeout: int = 3600, workers: int = 1,
               overwrite: bool = False, log: Callable[[str], None] = print) -> BookResult:
    """Write the book into `out`; run the lessons first (as notebooks, into `out/runs/lesson_NN/`) unless
    `from_dir` holds their earlier results (`from_dir/lesson_NN/`). Returns what was written; lessons whose run
    failed are in `failed` (their pages show the error)."""
    out = Path(out)
    _claim_book_folder(out, overwrite)
    asked = None if lessons is None else {str(n) for n in lessons}
    wanted = [x for x in course.LESSONS if course.lesson_path(x).exists() and (asked is None or str(x.number) in asked)]
    if asked is not None:
        unknown = sorted(asked - {str(x.number) for x in course.LESSONS})
        if unknown:
            raise ValueError(f"there is no lesson {unknown[0]}; lessons: "
                             f"{', '.join(str(x.number) for x in course.LESSONS)}")
    pages = [LessonPage(x.number, x.title, x.file) for x in wanted]
    runs_root = (out / "runs").resolve() if from_dir is None else Path(from_dir).resolve()
    if from_dir is None:
        jobs = [{"number": p.number, "out": str(runs_root / f"lesson_{course.lesson_slug(p.number)}"), "quick": quick,
                 "seed": seed, "timeout": timeout} for p in pages]
        log(f"running {len(jobs)} lessons as notebooks{' (--quick)' if quick else ''}, {workers} at a time, into "
            f"{out / 'runs'}")
        t0 = time.perf_counter()
        results = run_parallel(run_lesson_notebook, jobs, workers=workers)
        for page, res in zip(pages, results):
            page.seconds, page.error = res["seconds"], res["error"]
            log(f"  lesson {page.number}: {res['seconds']:.0f} s" + (f", FAILED: {res['error']}" if res["error"]
                                                                      else ""))
        log(f"lessons ran in {time.perf_counter() - t0:.0f} s")
    elif not runs_root.is_dir():
        raise FileNotFoundError(f"--from {from_dir}: no such folder (it should hold lesson_NN/ folders of earlier "
                                "`offline-rl lesson N --out DIR/lesson_NN` runs)")
    for page in pages:  # a lesson's full run, else (--from) its quick run's results/lesson_NN_quick/
        _read_run(page, course.lesson_results_dir(runs_root, page.number))
    scrub = Scrubber([(runs_root, "results"), (out.resolve(), "book"), (course.REPO_ROOT, "."),
                      (Path.cwd().resolve(), "."), (Path.home().resolve(), "~")])
    (out / "style.css").write_text(CSS + _pygments_css())
    written = []
    order = reading_order(pages)  # each exercise right after its lesson
    links = [(lesson_page_name(x.number), f"Lesson {x.number}") if isinstance(x, LessonPage) else
             (exercise_page_name(x.number), f"Exercise {x.number}") for x in order]
    for i, item in enumerate(order):
        kind = "Lesson" if isinstance(item, LessonPage) else "Exercise"
        body = _lesson_body(item, out, scrub, quick) if kind == "Lesson" else _exercise_body(item, scrub)
        if "<h1>" not in body:  # a lesson ("# Lesson N — ...") or an exercise may open with its own heading
            body = f"<h1>{kind} {item.number}: {html.escape(item.title)}</h1>\n" + body
        nav = _nav(links[i - 1] if i > 0 else None, links[i + 1] if i + 1 < len(links) else None)
        path = out / links[i][0]
        path.write_text(_page(f"{kind} {item.number}: {item.title}", body, nav))
        written.append(path)
    source = (f"Lessons run for this book on {time.strftime('%Y-%m-%d')} (seed {seed})." if from_dir is None else
              f"Built on {time.strftime('%Y-%m-%d')} from earlier runs of the lessons.")
    index = out / "index.html"
    index.write_text(_page("offline-rl: the course", "<h1>offline-rl: the course</h1>\n"
                           + _index_body(pages, quick or any((p.summary or {}).get("quick") for p in pages), source,
                                         scrub), _nav(None, links[0] if links else None)))
    written.insert(0, index)
    failed = [p.number for p in pages if p.error]
    manifest = {"pages": [p.name for p in written], "quick": quick, "from": from_dir is not None,
                "lessons": {str(p.number): {"figures": p.figures, "error": p.error, "seconds": p.seconds,
                                            "claims": (p.summary or {}).get("claims")} for p in pages}}
    (out / "book.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return BookResult(out=out, pages=written, lessons=pages, failed=failed)


def local_links(page: Path) -> list[str]:
    """Every href and src of a page (not #anchors, not links to web pages a reader may follow when online)."""
    return [link for attr, link in re.findall(r'(href|src)="([^"]+)"', page.read_text())
            if not link.startswith("#") and not (attr == "href" and re.match(r"^https?://", link))]


def check_links(out: str | Path) -> list[str]:
    """Broken links of a built book: a page or image that is missing, or anything loaded from outside it."""
    out = Path(out).resolve()
    problems = []
    for page in sorted(out.glob("*.html")):
        for link in local_links(page):
            if re.match(r"^[a-z]+:", link) or link.startswith("/"):
                problems.append(f"{page.name}: {link} is outside the book")
                continue
            target = (page.parent / link.split("#")[0]).resolve()
            if out not in target.parents and target != out:
                problems.append(f"{page.name}: {link} points outside the book")
            elif not target.is_file():
                problems.append(f"{page.name}: {link} does not exist")
    return problems
