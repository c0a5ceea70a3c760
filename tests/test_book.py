"""`offline-rl book`: the quick book's pages, links and images, its claims tables, pages that name no folder of
the machine that built it, a book from earlier runs (`--from`), and a real headless browser rendering it; exercise
pages with their instructions and hints, lessons' TeX as MathML, harness cells folded, tables as tables, bottom
navigation, and screenshots of every quick-book page for a person to look at.

The quick book is the session fixture `quick_book` (tests/conftest.py): every lesson (NOTEBOOK_LESSONS) runs
once as a notebook.
"""

import ast
import html
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import NOTEBOOK_LESSONS

from offline_rl import course
from offline_rl.cli import main

pytest.importorskip("markdown_it")
from offline_rl.course.book import check_links, local_links  # noqa: E402

FORBIDDEN = [re.compile(p) for p in (r"/work/", r"shared/data", r"/root\b", r"/home/\w", r"pytest-of-",
                                     r"/tmp/[\w.-]{6,}", r'src="https?:')]


def _pages(out: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(Path(out).glob("*.html"))}


@pytest.mark.slow
def test_quick_book_has_every_page_and_every_link_and_image_works(quick_book):
    from PIL import Image

    out = Path(quick_book.out)
    pages = _pages(out)
    expected = {"index.html"} | {f"lesson_{course.lesson_slug(n)}.html" for n in NOTEBOOK_LESSONS} | {
        f"exercise_{e.number}.html" for e in course.EXERCISES}
    assert expected <= set(pages), sorted(pages)
    assert check_links(out) == []
    images = {link for page in out.glob("*.html") for link in local_links(page) if link.endswith(".png")}
    assert len(images) >= 5
    for link in images:
        with Image.open(out / link) as im:
            im.verify()
        with Image.open(out / link) as im:
            assert im.size[0] > 200 and im.size[1] > 150
    index = pages["index.html"]
    for name in expected - {"index.html"}:
        assert f'href="{name}"' in index, name
    assert quick_book.failed == [], quick_book.log


@pytest.mark.slow
@pytest.mark.parametrize("number", NOTEBOOK_LESSONS)
def test_lesson_page_has_prose_code_output_figures_and_its_claims(quick_book, number):
    out = Path(quick_book.out)
    page = (out / f"lesson_{course.lesson_slug(number)}.html").read_text()
    summary = json.loads((out / "runs" / f"lesson_{course.lesson_slug(number)}" / "summary.json").read_text())
    assert page.count("<h1>") == 1 and f"Lesson {number}" in page
    assert "<p>" in page and '<pre class="code' in page and '<pre class="out">' in page  # prose, code, output
    assert "lesson_args" in page and "QUICK" in page
    assert page.count("<img ") >= 1 and "--quick" in page  # figures, and the quick banner
    # each claim's verdict (holds / fails / not resolved), then, in a quick book, the recorded full run's, then
    # the numbers behind it
    cell = r'<td class="(?:true|false|open)">(holds|fails|not resolved)</td>|<td>(not in the record)</td>'
    rows = re.findall(rf'<tr><td><code>([^<]+)</code></td>(?:{cell})(?:{cell})<td>(.*?)</td>', page)
    assert {html.unescape(r[0]): r[1] for r in rows} == summary["verdicts"]
    recorded = {k: v or None for k, v in summary["recorded_claims"].items()}
    assert {html.unescape(r[0]): r[3] or None for r in rows} == recorded
    assert all(r[5].strip() for r in rows)
    assert "claims come out differently from the recorded full run" in page


@pytest.mark.slow
def test_no_page_names_a_folder_of_the_building_machine_or_the_network(quick_book):
    for name, text in _pages(quick_book.out).items():
        for pattern in FORBIDDEN:
            m = pattern.search(text)
            assert m is None, f"{name}: '{text[max(0, m.start() - 60):m.end() + 60]}'"


@pytest.mark.slow
def test_exercise_pages_give_the_instructions_and_what_to_write(quick_book):
    pages = _pages(quick_book.out)
    for ex in course.EXERCISES:
        page = pages[f"exercise_{ex.number}.html"]
        assert html.escape(ex.title.split()[0]) in page and f"offline-rl check {ex.number}" in page
        assert "YOUR CODE HERE" in page and ('<pre class="doc">' in page or '<div class="instructions">' in page)


def _fake_run(folder: Path, number: int, figure_src: Path) -> None:
    folder.mkdir(parents=True)
    shutil.copyfile(figure_src, folder / "some_figure.png")
    (folder / "output.txt").write_text("seed 0: return 123.4\n")
    (folder / "summary.json").write_text(json.dumps({
        "lesson": number, "quick": False, "figures": [f"results/lesson_{number:02d}/some_figure.png"],
        "claims": {"a_claim_that_holds": True, "a_claim_that_fails": False},
        "claim_details": {"a_claim_that_holds": "12.5 > 10", "a_claim_that_fails": "3 of 5 seeds, not 4"}}))


def test_book_from_earlier_runs_uses_their_results_and_runs_nothing(tmp_path, monkeypatch):
    from offline_rl import plotting

    monkeypatch.chdir(tmp_path)
    fig, ax = plotting.new_figure()
    ax.plot([0, 1], [0, 1])
    ax.set(title="t", xlabel="x", ylabel="y")
    png = plotting.save(fig, tmp_path / "f.png")
    _fake_run(tmp_path / "results" / "lesson_01", 1, png)  # what `offline-rl lesson 1` leaves (no notebook)
    assert main(["book", "--from", "results", "--lessons", "1,2", "--out", "mybook"]) == 0
    page = (tmp_path / "mybook" / "lesson_01.html").read_text()
    assert "seed 0: return 123.4" in page and "3 of 5 seeds, not 4" in page and 'class="false">fails' in page
    assert "figures/lesson_01/some_figure.png" in page and check_links(tmp_path / "mybook") == []
    assert "# %%" not in page and "lesson_args" in page  # the lesson's text and code, from its file
    page2 = (tmp_path / "mybook" / "lesson_02.html").read_text()
    assert "No results of this lesson were found" in page2
    assert not (tmp_path / "mybook" / "runs").exists()  # nothing was run


def test_book_refuses_a_folder_that_holds_something_else(tmp_path, capsys):
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "mine.txt").write_text("keep me")
    (tmp_path / "results").mkdir()
    with pytest.raises(SystemExit) as e:
        main(["book", "--from", str(tmp_path / "results"), "--out", str(tmp_path / "notes")])
    assert e.value.code == 2 and "--overwrite" in capsys.readouterr().err
    assert (tmp_path / "notes" / "mine.txt").read_text() == "keep me"
    with pytest.raises(SystemExit) as e:
        main(["book", "--quick", "--from", str(tmp_path / "results")])
    assert e.value.code == 2


def _text(page_html: str) -> str:
    """What a reader sees of a page's HTML: tags removed, entities decoded, whitespace runs made one space."""
    return re.sub(r"\s+", " ", html.unescape(re.sub(r"<[^>]+>", "", page_html)))


def _fake_notebook_page(tmp_path: Path):
    """Lesson 1's page rendered from a made-up executed notebook: prose, a teaching cell, a harness cell with
    its printed claim, and a table displayed by `LessonReport.table` (as a kernel shows it)."""
    import nbformat
    from nbformat.v4 import new_code_cell, new_markdown_cell, new_output

    from offline_rl.course.book import LessonPage, Scrubber, _lesson_body

    table = {"text/plain": course.text_table(["method", "return"], [["BC", "12.5"], ["CQL", "480.0"]]),
             "text/markdown": course.markdown_table(["method", "return"], [["BC", "12.5"], ["CQL", "480.0"]])}
    cells = [new_markdown_cell("Some prose with $\\gamma^t$."),
             new_code_cell("q = teach_me()", outputs=[new_output("stream", name="stdout", text="taught\n")]),
             new_code_cell("report.claim('bounded', q < 100, f'q {q:.1f}')", metadata={"tags": ["harness"]},
                           outputs=[new_output("stream", name="stdout", text="  [holds] bounded: q 42.0\n")]),
             new_code_cell("report.table(headers, rows)", outputs=[new_output("display_data", data=table)])]
    page = LessonPage(1, "t", "01_distribution_shift.py", notebook=nbformat.v4.new_notebook(cells=cells))
    return _lesson_body(page, tmp_path, Scrubber([]), quick=False)


def test_a_harness_cell_is_folded_its_output_in_view_and_a_table_is_a_table(tmp_path):
    body = _fake_notebook_page(tmp_path)
    folds = re.findall(r'<details class="harness"><summary>how this is measured</summary>(.*?)</details>', body, re.S)
    assert len(folds) == 1 and "report.claim" in _text(folds[0])  # the harness code, folded
    assert "teach_me" not in _text(folds[0]) and "teach_me" in _text(body)  # the lesson's code is not
    after = body.split("</details>", 1)[1]
    assert "[holds] bounded: q 42.0" in _text(after)  # what the harness printed stays in view
    tables = re.findall(r"<table>(.*?)</table>", after, re.S)
    assert any("<th>method</th>" in tb and "<td>480.0</td>" in tb for tb in tables), tables
    assert "|---|" not in body and "<math" in body


def test_exercise_pages_show_markdown_or_docstring_instructions_and_every_hint(small_book):
    from offline_rl.course.book import exercise_stubs
    from offline_rl.course.cells import read_cells

    for ex in course.EXERCISES:
        text = course.exercise_path(ex).read_text()
        page = _text((small_book / f"exercise_{ex.number}.html").read_text())
        markdown = [c.source for c in read_cells(text) if c.kind == "markdown"]
        if markdown:  # the instructions' first paragraph after its title, as a reader sees it
            first = markdown[0].split("\n\n")[1] if markdown[0].startswith("# ") else markdown[0].split("\n\n")[0]
            prose = re.sub(r"\$[^$]*\$", " ", first)  # its words, not its formulas
            words = [w for w in re.sub(r"[`*]", " ", prose).split() if w.isalpha() and len(w) > 3][:12]
            assert words and all(w in page for w in words), (ex.file, words)
        docstring = ast.get_docstring(ast.parse(text))
        assert markdown or docstring, ex.file  # its instructions are somewhere ...
        if docstring:  # ... and on its page
            assert all(re.sub(r"\s+", " ", line).strip() in page for line in docstring.splitlines()), ex.file
        stubs = exercise_stubs(text)
        assert stubs, ex.file
        hints = [ln.strip().lstrip("# ").strip() for stub in stubs for ln in stub.splitlines()
                 if ln.strip().startswith("#")]
        assert hints and all(h in page for h in hints), ex.file  # every hint kept, not only YOUR CODE HERE
        assert page.count("Exercise") >= 1 and f"offline-rl check {ex.number}" in page


def test_every_page_has_bottom_navigation_and_the_index_names_the_newsletter(small_book):
    from offline_rl.course.book import COURSE_SOURCE

    pages = _pages(small_book)
    last = json.loads((Path(small_book) / "book.json").read_text())["pages"][-1]  # in reading order
    for name, text in pages.items():
        navs = re.findall(r"<nav( class=\"bottom\")?>(.*?)</nav>", text, re.S)
        assert len(navs) == 2 and navs[-1][0] and navs[-1][1] == navs[0][1], name  # the top's links, repeated
        assert "&rarr;" in navs[-1][1] or name == last, name  # a next link (not on the last page)
    assert "Learn AI #115" in COURSE_SOURCE and "Learn AI #115" in html.unescape(pages["index.html"])


def test_lessons_write_their_equations_in_tex_that_all_becomes_mathml():
    pytest.importorskip("latex2mathml")
    from offline_rl.course.book import _markdown
    from offline_rl.course.cells import read_cells

    md = _markdown()
    with_math = []
    for lesson in course.LESSONS:
        markdown = [c.source for c in read_cells(course.lesson_path(lesson).read_text()) if c.kind == "markdown"]
        rendered = "\n".join(md(src) for src in markdown)
        outside_math = re.sub(r"<math.*?</math>", "", rendered, flags=re.S)
        if "<math" in rendered:
            with_math.append(lesson.number)
        # every $...$ was converted (no dollar left), and by latex2mathml (no TeX command shown as text)
        assert "$" not in outside_math, lesson.file
        assert not re.search(r"\\[a-zA-Z]+", _text(rendered)), (lesson.file, re.findall(r".{20}\\[a-z]+.{20}",
                                                                                       _text(rendered)))
        plain = "\n".join(re.sub(r"\$\$.*?\$\$|\$[^$]*\$", "", src, flags=re.S) for src in markdown)
        ascii_math = re.findall(r"gamma\^|sum_[jtk]\b|mu_E =|E_\(s,\s?a\)|logsumexp_a|exp\(beta", plain)
        assert not ascii_math, (lesson.file, ascii_math)  # the formulas are TeX, not ASCII
    assert {0, 1, 2, 3, 4, 5, 6} <= set(with_math), with_math


def test_tex_becomes_mathml_and_plain_text_math_stays_as_written():
    pytest.importorskip("latex2mathml")
    from offline_rl.course.book import _markdown

    html = _markdown()("The bound is $\\frac{1}{1-\\gamma}$ and\n\n    y = r + gamma * max_a' Q(s', a')\n")
    assert "<math" in html and "<mfrac>" in html and "$" not in html
    assert "<pre><code>y = r + gamma * max_a' Q(s', a')" in html


# ---------------------------------------------------------------------- a real browser
def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def _browser(*args: str, timeout: int = 90) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory(prefix="chromium_profile_") as profile:
        return subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu",
                               "--disable-background-networking", "--disable-component-update", "--disable-sync",
                               "--no-first-run", f"--user-data-dir={profile}", "--hide-scrollbars",
                               "--virtual-time-budget=5000", *args], capture_output=True, text=True, timeout=timeout)


def _renders_with_its_figures(book_dir: Path, page: str, tmp_path: Path) -> None:
    from PIL import Image

    url = (book_dir / page).resolve().as_uri()
    dom = _browser("--dump-dom", url).stdout
    n_images = len(re.findall(r"<img ", (book_dir / page).read_text()))
    m = re.search(r'data-figures="(\d+)/(\d+)"', dom)
    assert m, dom[:500]  # the page's script ran after the load event
    assert int(m.group(1)) == int(m.group(2)) == n_images, "figures that failed to load: " + m.group(0)
    assert 'class="missing"' not in dom  # no figure marked as failed to load

    shot = tmp_path / f"{page}.png"
    _browser("--window-size=1280,1400", f"--screenshot={shot}", url)  # figures are "at a glance" at the top
    pixels = np.asarray(Image.open(shot).convert("RGB"), dtype=np.int32)
    assert pixels.std() > 10  # not blank
    assert (pixels.sum(-1) < 200).sum() > 2000  # text was drawn
    if n_images:  # the same page with its images hidden looks different where the figures are: they were painted
        probe = book_dir / f"_probe_{page}"
        hide = "<style>img { visibility: hidden }</style></head>"
        probe.write_text((book_dir / page).read_text().replace("</head>", hide))
        try:
            _browser("--window-size=1280,1400", f"--screenshot={tmp_path / 'hidden.png'}", probe.resolve().as_uri())
        finally:
            probe.unlink()
        hidden = np.asarray(Image.open(tmp_path / "hidden.png").convert("RGB"), dtype=np.int32)
        changed = (np.abs(pixels - hidden).sum(-1) > 30).sum()
        assert changed > 5000, changed


@pytest.fixture(scope="module")
def small_book(tmp_path_factory):
    """A book built in seconds from one made-up run of lesson 1 (`--from`), with a real figure."""
    from offline_rl import plotting
    from offline_rl.course.book import build_book

    root = tmp_path_factory.mktemp("small_book")
    fig, ax = plotting.new_figure()
    ax.plot([0, 1, 2], [0, 2, 1], lw=4, label="C0")
    ax.bar([0.5, 1.5], [1.5, 0.5], color="C1", label="C1")
    ax.set(title="t", xlabel="x", ylabel="y")
    png = plotting.save(fig, root / "f.png")
    _fake_run(root / "results" / "lesson_01", 1, png)
    build_book(root / "book", from_dir=root / "results", lessons=[1], log=lambda _: None)
    return root / "book"


@pytest.mark.skipif(_chromium() is None, reason="no headless browser (apt-get install chromium)")
@pytest.mark.parametrize("page", ["index.html", "lesson_01.html"])
def test_a_headless_browser_renders_a_page_and_its_figures(small_book, page, tmp_path):
    _renders_with_its_figures(small_book, page, tmp_path)


@pytest.mark.slow
@pytest.mark.skipif(_chromium() is None, reason="no headless browser (apt-get install chromium)")
@pytest.mark.parametrize("page", ["index.html", "lesson_01.html"])
def test_a_headless_browser_renders_the_quick_book_and_its_figures(quick_book, page, tmp_path):
    _renders_with_its_figures(Path(quick_book.out), page, tmp_path)


@pytest.mark.skipif(_chromium() is None, reason="no headless browser (apt-get install chromium)")
def test_the_browser_check_sees_a_figure_that_does_not_load(small_book, tmp_path):
    broken = tmp_path / "book"
    shutil.copytree(small_book, broken)
    for png in (broken / "figures").rglob("*.png"):
        png.unlink()
    dom = _browser("--dump-dom", (broken / "lesson_01.html").resolve().as_uri()).stdout
    assert re.search(r'data-figures="0/2"', dom) and 'class="missing"' in dom


def _lessons_with_tex() -> set[int | str]:
    from offline_rl.course.cells import read_cells

    return {x.number for x in course.LESSONS if course.lesson_path(x).exists()
            and any(c.kind == "markdown" and "$" in c.source for c in read_cells(course.lesson_path(x).read_text()))}


@pytest.mark.slow
@pytest.mark.skipif(_chromium() is None, reason="no headless browser (apt-get install chromium)")
def test_the_quick_book_in_a_browser_instructions_math_folds_no_stray_values_and_screenshots(quick_book, tmp_path):
    """Every page of the quick book as Chromium builds it: exercise 3's instructions, MathML on each lesson page
    whose text has TeX, harness cells folded, no `PosixPath(` or raw `|---|`, a bottom navigation. Screenshots
    of every page are left for a person to look at (the folder is printed; `pytest -s` shows it)."""
    from PIL import Image

    from offline_rl.course.cells import read_cells

    out = Path(quick_book.out)
    shots = tmp_path / "screenshots"
    shots.mkdir()
    print(f"\nscreenshots of the quick book's pages: {shots}")
    with_tex = _lessons_with_tex()
    for page in sorted(out.glob("*.html")):
        uri = page.resolve().as_uri()
        dom = _browser("--dump-dom", uri).stdout
        assert "</main>" in dom, page.name
        assert "PosixPath(" not in dom and "|---|" not in dom, page.name
        bottom = re.search(r'<nav class="bottom">(.*?)</nav>', dom, re.S)
        assert bottom and 'href="index.html"' in bottom.group(1), page.name
        if page.name.startswith("lesson_"):
            lesson = next(x for x in course.LESSONS if x.slug == page.stem.split("_")[1])
            if lesson.number in with_tex:
                assert "<math" in dom, page.name
            n_harness = sum(c.is_harness for c in read_cells(course.lesson_path(lesson).read_text()))
            assert dom.count('<details class="harness">') == n_harness, page.name
        shot = shots / f"{page.stem}.png"
        _browser("--window-size=1280,2400", f"--screenshot={shot}", uri)
        pixels = np.asarray(Image.open(shot).convert("RGB"), dtype=np.int32)
        assert pixels.std() > 10 and (pixels.sum(-1) < 200).sum() > 2000, shot  # not blank: text was drawn
    ex3 = next(e for e in course.EXERCISES if e.number == 3)
    instructions = next(c.source for c in read_cells(course.exercise_path(ex3).read_text()) if c.kind == "markdown")
    dom = _text(_browser("--dump-dom", (out / "exercise_3.html").resolve().as_uri()).stdout)
    plain = [s for s in re.split(r"(?<=[.?!])\s+", re.sub(r"\s+", " ", instructions)) if len(s) > 40]
    sentences = [s for s in plain if not any(mark in s for mark in "$`*#")]  # prose that renders as written
    assert sentences and all(s in dom for s in sentences), [s for s in sentences if s not in dom]
