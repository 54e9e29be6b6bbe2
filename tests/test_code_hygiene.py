"""Docstrings and comments of the package say what the code does and why, not how it ran.

Measured figures, dates, cards and the history of changes belong in docs/ (dated, with the
machine); the code's prose is scanned here for the obvious signs of them. The source paper is
cited by its authors (Tessler, Mankowitz & Mannor 2019), never as "the seed", which reads as the
RNG seed. The files are read as text (``ast`` for docstrings, ``tokenize`` for comments), never
imported.
"""

import ast
import io
import pathlib
import re
import tokenize

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
SCANNED = ("rcpo_jax", "envs")

# A year is allowed only as part of a citation: author names (or a venue) right before it,
# "Tessler, Mankowitz & Mannor (2019)", "Stooke, Achiam & Abbeel, ICML 2020", "Altman 1999".
CITATION = re.compile(r"(?:[A-Z][A-Za-z-]+,?\s+(?:&\s+|and\s+)?)+(?:[A-Z]{2,}\s+)?\(?(?:19|20)\d\d\)?(?![-/\d])")

RUN_HISTORY = {
    "a year or date": re.compile(r"\b20[0-3]\d\b|\b20\d\d-\d\d-\d\d\b"),
    "a card name": re.compile(r"\b(?:[AHV]100|H200|B200)\b"),
    "a throughput figure": re.compile(r"\d[\d,.]*\s*[kKM]?\s+(?:env\s+)?steps/s\b|\d\s*steps/s\b"),
    "a time in ms or us": re.compile(r"\d(?:[\d,.]*\d)?\s*(?:ms|µs|μs)\b"),
    "a memory figure": re.compile(r"\d(?:[\d.]*\d)?\s*(?:GiB|MiB|GB|MB)\b"),
    "a speed-up figure": re.compile(r"\b\d+(?:\.\d+)?\s*x\s+(?:faster|slower|speed-?up)\b"),
    "a report of a run": re.compile(
        r"\b(?:seen here|we saw|we measured|measured on an?|in both of two tries)\b", re.IGNORECASE
    ),
    "a history of changes": re.compile(
        r"\b(?:formerly|used to be|in an earlier version|since the fix)\b", re.IGNORECASE
    ),
    "the paper called the seed": re.compile(r"\bthe seed's\b|\bseed (?:notation|summary|paper)\b", re.IGNORECASE),
}


def findings(text):
    """``[(what, matched text)]`` of the run-history patterns in one docstring or comment."""
    text = CITATION.sub(" ", text)
    return [(what, m.group(0)) for what, pattern in RUN_HISTORY.items() for m in pattern.finditer(text)]


def prose(path):
    """``[(line, text)]`` of every docstring (any bare string statement: module, class and
    function docstrings and attribute docstrings) and every comment of a Python file, one entry
    per line."""
    source = path.read_text(encoding="utf-8")
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            out += [(node.lineno + i, line) for i, line in enumerate(node.value.value.splitlines())]
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            out.append((token.start[0], token.string))
    return out


def scanned_files():
    return sorted(p for folder in SCANNED for p in (REPO / folder).rglob("*.py"))


def problems_in(path, root=REPO):
    """``["FILE:LINE: what: 'match'"]`` for every run-history pattern in ``path``'s prose."""
    name = path.relative_to(root)
    lines = prose(path)
    problems = [f"{name}:{number}: {what}: {match!r}" for number, text in lines for what, match in findings(text)]
    # a figure wrapped over two lines of a docstring ("355" / "ms"): what only the joined pair shows
    for (number, first), (next_number, second) in zip(lines, lines[1:]):
        if next_number == number + 1:
            alone = findings(first) + findings(second)
            problems += [
                f"{name}:{number}: {what}: {match!r}"
                for what, match in findings(first + " " + second.strip())
                if (what, match) not in alone
            ]
    return problems


def test_docstrings_and_comments_hold_no_run_history():
    files = scanned_files()
    assert len(files) > 20  # the walk found the package
    problems = [problem for path in files for problem in problems_in(path)]
    assert not problems, (
        "measured figures, dates or history in code prose (move them to docs/, dated, "
        "with the machine; cite Tessler, Mankowitz & Mannor (2019) for the paper):\n" + "\n".join(problems)
    )


def test_the_scan_reads_docstrings_comments_and_wrapped_figures(tmp_path):
    path = tmp_path / "module.py"
    path.write_text('''"""A module.

Its step took 355
ms on one card.
"""

X = 1
"""An attribute docstring: H100."""


def f():
    """Fine."""
    return "a string, not prose: 2026-12-15, 8.8 ms"  # a comment: 2026-12-15
''')
    assert problems_in(path, tmp_path) == [
        "module.py:8: a card name: 'H100'",
        "module.py:13: a year or date: '2026'",
        "module.py:3: a time in ms or us: '355 ms'",
    ]


@pytest.mark.parametrize(
    "text",
    [
        "8.8 ms of a 355 ms Ant step less on an H100",
        "Seen here (jax 0.10.2, 2 cores): in both of two tries",
        "rcpo-jax 0.91M env steps/s on one card",
        "1,835 env steps/s",
        "runs dated 2026-12-15 used per-array Adam states",
        "This is the seed's eq. 8 gradient",
        "in the seed notation",
        "peak 1.19 GiB",
        "a 40 µs launch",
        "# bfloat16 is 1.4x faster",
        "the guard formerly ran after the auto-reset",
    ],
)
def test_the_scan_flags_run_history(text):
    assert findings(text), text


@pytest.mark.parametrize(
    "text",
    [
        "The Lagrangian side of RCPO (Tessler, Mankowitz & Mannor 2019): penalized reward",
        "the notation of Tessler, Mankowitz & Mannor (2019)",
        "PID Lagrangian (Stooke, Achiam & Abbeel, ICML 2020) on top of the integral term.",
        "A finite CMDP (Altman 1999) has S states",
        "The summary dict (final metrics, compile and training seconds, env steps/s).",
        "(from the same seed's stream)",
        "The member's setting without the seed (what seeds are averaged over).",
        "The inverse-power form meets the Robbins-Monro conditions for 0.5 < power <= 1",
        "``B * n**3 // 3 >= 200,000``: 219 for Ant (14 dofs)",
        "a 6 x 10 map; 80x the safe route's risk",
        "3 x 2048 envs vmapped in one jit",
        "seconds as ``H:MM:SS``",
    ],
)
def test_the_scan_passes_legitimate_prose(text):
    assert not findings(text), findings(text)
