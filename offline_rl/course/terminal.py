"""A lesson in the terminal, read like the notebook: its prose as wrapped text before the output of its code.

`run_lesson(path, argv)` runs a lesson file cell by cell (the cells of `offline_rl.course.cells`, the same ones
the notebook and the book show), in one namespace, as `__main__` with `sys.argv` set so `lesson_args` reads
the options. Before each code cell runs, the markdown cells before it are printed as plain text
(`markdown_to_text`): headings underlined, lists and quotes kept, code spans kept, TeX `$...$` in a plain
form (`tex_to_text`: `\\gamma^t` -> `γᵗ`, `\\frac{a}{b}` -> `a/b`). Code is not printed (the lessons' own
`show_source` listings are output, and stay). Tracebacks point into the lesson file: each cell is compiled
with the file's name and its own line numbers.
"""

from __future__ import annotations
import __future__

import re
import sys
import textwrap
import types
from pathlib import Path
from typing import TextIO

from offline_rl.course import text_table
from offline_rl.course.cells import Cell, read_cells

WIDTH = 100  # columns of the wrapped prose

# --- TeX to plain text -------------------------------------------------------------------------------------

_SYMBOLS = {
    # Greek (lower and the capitals TeX has)
    "alpha": "α", "beta": "β", "gamma": "γ", "delta": "δ", "epsilon": "ε", "varepsilon": "ε", "zeta": "ζ",
    "eta": "η", "theta": "θ", "vartheta": "θ", "iota": "ι", "kappa": "κ", "lambda": "λ", "mu": "μ", "nu": "ν",
    "xi": "ξ", "pi": "π", "rho": "ρ", "sigma": "σ", "tau": "τ", "upsilon": "υ", "phi": "φ", "varphi": "φ",
    "chi": "χ", "psi": "ψ", "omega": "ω", "Gamma": "Γ", "Delta": "Δ", "Theta": "Θ", "Lambda": "Λ", "Xi": "Ξ",
    "Pi": "Π", "Sigma": "Σ", "Phi": "Φ", "Psi": "Ψ", "Omega": "Ω",
    # operators and relations
    "sum": "Σ", "prod": "Π", "int": "∫", "nabla": "∇", "partial": "∂", "infty": "∞", "cdot": "·", "cdots": "⋯",
    "ldots": "…", "dots": "…", "times": "×", "div": "÷", "pm": "±", "mp": "∓", "leq": "≤", "le": "≤", "geq": "≥",
    "ge": "≥", "neq": "≠", "ne": "≠", "approx": "≈", "sim": "~", "propto": "∝", "equiv": "≡", "in": "∈",
    "notin": "∉", "subset": "⊂", "subseteq": "⊆", "cup": "∪", "cap": "∩", "forall": "∀", "exists": "∃",
    "to": "→", "rightarrow": "→", "leftarrow": "←", "Rightarrow": "⇒", "Leftarrow": "⇐", "mapsto": "↦",
    "gets": "←", "mid": "|", "vert": "|", "lvert": "|", "rvert": "|", "Vert": "‖", "lVert": "‖", "rVert": "‖",
    "|": "‖", "langle": "⟨", "rangle": "⟩", "star": "*", "ast": "*", "circ": "∘", "prime": "′", "ell": "ℓ",
    "top": "ᵀ", "{": "{", "}": "}", "%": "%", "$": "$", "&": "&", "#": "#", "_": "_",
    # spacing
    ",": " ", ";": " ", ":": " ", "!": "", " ": " ", "quad": "  ", "qquad": "   ", "\\": " ",
    # named functions: the name itself
    "log": "log", "exp": "exp", "max": "max", "min": "min", "arg": "arg", "argmax": "argmax", "argmin": "argmin",
    "sup": "sup", "inf": "inf", "lim": "lim", "sin": "sin", "cos": "cos", "tanh": "tanh", "det": "det",
    "Pr": "Pr", "softmax": "softmax",
    # sizing that only matters when typeset
    "left": "", "right": "", "big": "", "Big": "", "bigg": "", "Bigg": "", "bigl": "", "bigr": "", "Bigl": "",
    "Bigr": "", "displaystyle": "", "limits": "", "nolimits": "",
}
_RELATIONS = {"sim", "leq", "le", "geq", "ge", "neq", "ne", "approx", "propto", "equiv", "in", "notin", "to",
              "rightarrow", "leftarrow", "Rightarrow", "Leftarrow", "mapsto", "gets", "times", "subset", "subseteq"}
_BLACKBOARD = {"E": "𝔼", "R": "ℝ", "N": "ℕ", "Z": "ℤ", "P": "ℙ", "Q": "ℚ", "1": "𝟙"}
_ACCENTS = {"bar": "\u0304", "overline": "\u0304", "hat": "\u0302", "widehat": "\u0302", "tilde": "\u0303",
            "widetilde": "\u0303", "dot": "\u0307", "vec": "\u20d7"}
_TEXT_MACROS = {"text", "textrm", "textbf", "textit", "mathrm", "mathbf", "mathit", "mathsf", "mathtt",
                "operatorname", "boldsymbol", "bm", "mathcal", "emph"}
_SUPERSCRIPT = dict(zip("0123456789+-=()nitTkjᵀ′", "⁰¹²³⁴⁵⁶⁷⁸⁹⁺⁻⁼⁽⁾ⁿⁱᵗᵀᵏʲᵀ′"))
_SUBSCRIPT = dict(zip("0123456789+-=()aehijklmnoprstuvx", "₀₁₂₃₄₅₆₇₈₉₊₋₌₍₎ₐₑₕᵢⱼₖₗₘₙₒₚᵣₛₜᵤᵥₓ"))


def _group(tex: str, i: int) -> tuple[str, int]:
    """The argument starting at `tex[i]`: a {...} group (its inside), a \\macro, or one character; and the end."""
    while i < len(tex) and tex[i] == " ":
        i += 1
    if i >= len(tex):
        return "", i
    if tex[i] == "{":
        depth, j = 0, i
        while j < len(tex):
            if tex[j] == "\\":
                j += 2
                continue
            depth += {"{": 1, "}": -1}.get(tex[j], 0)
            if depth == 0:
                return tex[i + 1:j], j + 1
            j += 1
        return tex[i + 1:], len(tex)
    if tex[i] == "\\":
        m = re.match(r"\\([A-Za-z]+|.)", tex[i:])
        return m.group(0), i + len(m.group(0))
    return tex[i], i + 1


def _is_atom(text: str) -> bool:
    """A plain-text operand that needs no parentheses around it: one symbol, number or name (γ, 12, log x no)."""
    return bool(re.fullmatch(r"[\w.′']+", text)) or len(text) == 1


def _script(text: str, table: dict[str, str], mark: str) -> str:
    """A sub- or superscript: in Unicode script letters when every character has one and it is no word
    (`t+1` -> `ₜ₊₁`, but `_expert` stays), else `_x` / `^(x y)`."""
    if text and all(c in table for c in text) and not re.search(r"[A-Za-z]{2}", text):
        return "".join(table[c] for c in text)
    return mark + (text if _is_atom(text) else f"({text})")


def tex_to_text(tex: str) -> str:
    """A TeX formula in a plain, readable form: `\\frac{1}{1-\\gamma}` -> `1/(1-γ)`, `\\mathbb{E}` -> `𝔼`,
    `\\sum_t \\gamma^t r_t` -> `Σₜ γᵗ rₜ`; an unknown macro `\\foo` becomes `foo`."""
    out: list[str] = []
    i = 0
    while i < len(tex):
        c = tex[i]
        if c == "\\":
            m = re.match(r"\\([A-Za-z]+|.)", tex[i:])
            name, i = m.group(1), i + len(m.group(0))
            if name in ("frac", "dfrac", "tfrac"):
                num, i = _group(tex, i)
                den, i = _group(tex, i)
                num, den = tex_to_text(num), tex_to_text(den)
                out.append(f"{num if _is_atom(num) else f'({num})'}/{den if _is_atom(den) else f'({den})'}")
                if i < len(tex) and (tex[i].isalnum() or tex[i] == "\\"):
                    out.append(" ")  # `\frac{1}{m}\sum` -> `1/m Σ`
            elif name == "sqrt":
                arg, i = _group(tex, i)
                arg = tex_to_text(arg)
                out.append(f"√{arg}" if _is_atom(arg) else f"√({arg})")
            elif name in ("mathbb", "mathds", "mathbbm"):
                arg, i = _group(tex, i)
                out.append("".join(_BLACKBOARD.get(ch, ch) for ch in arg))
            elif name in _ACCENTS:
                arg, i = _group(tex, i)
                arg = tex_to_text(arg)
                out.append(arg + _ACCENTS[name] if len(arg) == 1 else f"{arg}{_ACCENTS[name]}")
            elif name in _TEXT_MACROS:
                arg, i = _group(tex, i)
                out.append(arg if name.startswith("text") else tex_to_text(arg))
            elif name in ("begin", "end"):
                _, i = _group(tex, i)  # the environment's name: aligned, cases, ... (only layout)
            elif name in _RELATIONS:
                out.append(f" {_SYMBOLS[name]} ")
            else:
                out.append(_SYMBOLS.get(name, name))
                word = _SYMBOLS.get(name, name)
                if name.isalpha() and word.isalpha() and (len(word) > 1 or name in ("sum", "prod", "int")) \
                        and i < len(tex) and (tex[i].isalnum() or tex[i] == "\\"):
                    out.append(" ")  # `\log x` -> `log x`, `\log\sum` -> `log Σ`
        elif c in "_^":
            arg, i = _group(tex, i + 1)
            arg = tex_to_text(arg)
            out.append(_script(arg, _SUBSCRIPT if c == "_" else _SUPERSCRIPT, c))
            if re.match(r"\\[A-Za-z]", tex[i:i + 2]) and not re.match(r"\\(right|big|Big|[_^])", tex[i:i + 6]):
                out.append(" ")  # `\sum_{j=1}^{m}\sum_t` -> `Σⱼ₌₁^m Σₜ`
        elif c in "{}":
            i += 1  # grouping only
        elif c == "&":
            i += 1  # alignment
        elif c == "~":
            out.append(" ")
            i += 1
        else:
            out.append(c)
            i += 1
    return re.sub(r"[ \t]{2,}", " ", "".join(out)).strip()


# --- Markdown to plain text --------------------------------------------------------------------------------

_INLINE_MATH = re.compile(r"(?<![\\$])\$(?!\s)([^$\n]+?)(?<![\s\\])\$(?!\$)")  # pandoc's rule for $...$
_DISPLAY_MATH = re.compile(r"\$\$(.+?)\$\$", re.S)
_CODE_SPAN = re.compile(r"(`+)(.+?)\1")
_LINK = re.compile(r"!?\[([^\]]+)\]\(([^)\s]+)\)")
_BOLD = re.compile(r"\*\*(?=\S)(.+?)(?<=\S)\*\*|__(?=\S)(.+?)(?<=\S)__")
_ITALIC = re.compile(r"(?<![\w*])\*(?=[^\s*])(.+?)(?<=[^\s*])\*(?![\w*])|(?<![\w_])_(?=\S)(.+?)(?<=\S)_(?![\w_])")
_BULLET = re.compile(r"^(\s*)([-*+]|\d+[.)])\s+(.*)$")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
_TABLE_RULE = re.compile(r"^\s*\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?\s*$")


def inline_to_text(text: str) -> str:
    """One line's inline markup in plain text: code spans kept as `code`, $TeX$ converted, **bold**, *italic*
    and links reduced to their words (a link keeps its address in parentheses)."""
    spans: list[str] = []

    def keep(m: re.Match) -> str:  # code spans stay exactly as written, out of reach of the rules below
        spans.append(f"`{m.group(2)}`")
        return f"\x01{len(spans) - 1}\x02"

    text = _CODE_SPAN.sub(keep, text)
    text = _INLINE_MATH.sub(lambda m: tex_to_text(m.group(1)), text)
    text = _LINK.sub(lambda m: m.group(1) if m.group(2).startswith("#") else f"{m.group(1)} ({m.group(2)})", text)
    text = _BOLD.sub(lambda m: m.group(1) or m.group(2), text)
    text = _ITALIC.sub(lambda m: m.group(1) or m.group(2), text)
    return re.sub("\x01(\\d+)\x02", lambda m: spans[int(m.group(1))], text)


def _wrap(text: str, width: int, first: str = "", rest: str = "") -> list[str]:
    return textwrap.wrap(text, width=width, initial_indent=first, subsequent_indent=rest, break_long_words=False,
                         break_on_hyphens=False) or [first.rstrip()]


def _table(rows: list[str]) -> list[str]:
    """A markdown table as aligned columns (`text_table`, as `LessonReport.table` prints them)."""
    cells = [[inline_to_text(c.strip()) for c in r.strip().strip("|").split("|")] for r in rows
             if not _TABLE_RULE.match(r)]
    n = max(len(r) for r in cells)
    cells = [r + [""] * (n - len(r)) for r in cells]
    return text_table(cells[0], cells[1:]).splitlines()


def markdown_to_text(markdown: str, width: int = WIDTH) -> str:
    """A markdown cell as plain, wrapped text: headings underlined (= for #, - below), paragraphs wrapped to
    `width`, bullet and numbered lists with a hanging indent, `> quotes` kept as quotes, tables aligned,
    indented and fenced code kept verbatim, $$display$$ math on its own indented line."""
    markdown = _DISPLAY_MATH.sub(lambda m: "\n\n\x00" + tex_to_text(m.group(1).replace("\n", " ")) + "\n\n",
                                 markdown)
    lines = markdown.splitlines()
    out: list[str] = []
    paragraph: list[str] = []  # the lines of the block being gathered
    prefix = ""  # the block's quote prefix ("> " inside a quote)
    item: tuple[str, str] | None = None  # (first-line indent, continuation indent) of a list item

    def flush() -> None:
        nonlocal paragraph, item
        if paragraph:
            text = inline_to_text(" ".join(s.strip() for s in paragraph))
            first, rest = item if item else ("", "")
            out.extend(_wrap(text, width, prefix + first, prefix + rest))
        paragraph, item = [], None

    i = 0
    while i < len(lines):
        raw = lines[i]
        quote = re.match(r"^\s*>\s?", raw)
        line_prefix = "> " if quote else ""
        line = raw[quote.end():] if quote else raw
        if line_prefix != prefix:
            flush()
            prefix = line_prefix
        if line.startswith("\x00"):  # display math
            flush()
            out.extend(["", prefix + "    " + line[1:], ""])
        elif not line.strip():
            flush()
            if out and out[-1].strip(" >") != "":
                out.append(prefix.rstrip())
        elif line.lstrip().startswith("```"):
            flush()
            i += 1
            while i < len(lines) and not lines[i].lstrip().startswith("```"):
                out.append(prefix + "    " + lines[i])
                i += 1
        elif line.startswith("    ") and not paragraph and item is None:  # an indented code block
            flush()
            out.append(prefix + line.rstrip())
        elif heading := _HEADING.match(line):
            flush()
            title = inline_to_text(heading.group(2))
            if out and out[-1] != "":
                out.append("")
            out.append(prefix + title)
            out.append(prefix + ("=" if len(heading.group(1)) == 1 else "-") * len(title))
        elif line.lstrip().startswith("|"):
            flush()
            rows = []
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                rows.append(lines[i])
                i += 1
            out.extend(prefix + r for r in _table(rows))
            continue
        elif bullet := _BULLET.match(line):
            flush()
            indent, mark, rest = bullet.groups()
            item = (indent + mark + " ", indent + " " * (len(mark) + 1))
            paragraph = [rest]
        else:
            paragraph.append(line)
        i += 1
    flush()
    kept = [line for k, line in enumerate(out)  # one blank line between blocks, none at the ends
            if line.strip(" >") or (0 < k and out[k - 1].strip(" >") and any(x.strip(" >") for x in out[k:]))]
    return "\n".join(kept)


# --- running a lesson cell by cell -------------------------------------------------------------------------

def code_cell_lines(text: str, cells: list[Cell]) -> list[int]:
    """For each code cell, the 0-based line of the lesson file where its source starts (so a traceback's line
    numbers are the file's): the first line after a `# %%` code-cell marker that begins the cell's source."""
    lines = text.splitlines()
    markers = [k for k, line in enumerate(lines) if line.startswith("# %%") and "[markdown]" not in line
               and "[md]" not in line]
    starts, m = [], 0
    for cell in cells:
        if cell.kind != "code":
            continue
        first = cell.source.splitlines()[0]
        start = 0
        while m < len(markers):
            k = markers[m] + 1
            m += 1
            while k < len(lines) and not lines[k].strip():
                k += 1
            if k < len(lines) and lines[k] == first:
                start = k
                break
        starts.append(start)
    return starts


def _future_flags(code: types.CodeType) -> int:
    """The `from __future__` flags a compiled cell switched on, to carry into the cells after it."""
    return sum(getattr(__future__, f).compiler_flag for f in __future__.all_feature_names
               if code.co_flags & getattr(__future__, f).compiler_flag)


def run_lesson(path: Path | str, argv: list[str], stream: TextIO | None = None, width: int = WIDTH) -> None:
    """Run the lesson file at `path` cell by cell, as `__main__` with `sys.argv = [path, *argv]`, printing each
    run of markdown cells as plain text (`markdown_to_text`) before the code cell after it, and the last ones
    at the end. Exceptions (KeyboardInterrupt included) propagate to the caller; `sys.argv`, `sys.path` and
    `sys.modules["__main__"]` are restored."""
    path = Path(path)
    text = path.read_text()
    cells = read_cells(text)
    starts = iter(code_cell_lines(text, cells))
    main = types.ModuleType("__main__")
    main.__file__ = str(path)
    old_argv, old_path, old_main = sys.argv, list(sys.path), sys.modules.get("__main__")
    sys.argv = [str(path), *argv]
    sys.path.insert(0, str(path.parent))
    sys.modules["__main__"] = main
    flags, pending = 0, []

    def show_prose() -> None:
        if pending:
            out = stream or sys.stdout
            out.write("\n" + "\n\n".join(markdown_to_text(md, width) for md in pending) + "\n\n")
            out.flush()
            pending.clear()

    try:
        for cell in cells:
            if cell.kind == "markdown":
                pending.append(cell.source)
                continue
            show_prose()
            # Blank lines before the source: the compiled cell's line numbers are the file's.
            code = compile("\n" * next(starts) + cell.source + "\n", str(path), "exec", flags=flags,
                           dont_inherit=True)
            flags |= _future_flags(code)
            exec(code, main.__dict__)  # noqa: S102 - the lesson file is the program being run
        show_prose()
    finally:
        sys.argv, sys.path[:] = old_argv, old_path
        if old_main is not None:
            sys.modules["__main__"] = old_main
        else:
            del sys.modules["__main__"]


def interrupted_message(number: int | str, out: Path | str, started: float, rerun: str, existed: bool = True) -> str:
    """The one line a Ctrl-C'd lesson prints: what its output folder holds now, and the command that reruns it.

    `existed`: whether `out` held anything (but the lesson's marker) before this run began; when not, and the
    run saved nothing, the line says that the folder holds no results rather than "as it was".

    A lesson has no checkpoint to continue from: it reruns from the start (lesson 0b reuses its cached experts).
    A summary.json older than `started` (the time.time() the run began) describes an earlier run whose files
    this one has begun to replace, so it is removed when this run saved anything: a folder with a summary.json
    holds one complete run.
    """
    out = Path(out)
    files = sorted(p for p in out.iterdir() if p.is_file() and not p.name.startswith(".")) if out.is_dir() else []
    fresh = [p for p in files if p.stat().st_mtime >= started]
    summary = out / "summary.json"
    if summary in fresh:
        saved = f"its summary.json and {len(fresh) - 1} other file(s) are complete in {out}"
    elif fresh:
        if summary.exists():
            summary.unlink()
        names = ", ".join(p.name for p in fresh[:4]) + (", ..." if len(fresh) > 4 else "")
        saved = f"{out} holds {len(fresh)} file(s) of this run ({names}) and no summary.json"
    elif existed:
        saved = f"nothing of this run was saved ({out} is as it was)"
    else:
        saved = f"nothing of this run was saved ({out} holds no results, and held none before this run)"
    return f"lesson {number} interrupted: {saved}; run it again with: {rerun}"
