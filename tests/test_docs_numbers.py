"""The numbers the docs quote beside a link into docs/results/ are in the linked file(s).

Scope (docs/evaluation.md, "Numbers in the docs"): README.md and docs/*.md; a *unit* is a paragraph
or a list item (a list item also gets the links of the paragraph that introduces its list, the one
ending in ':' just before it); fenced code, tables, headings and HTML are not units. A unit whose
links reach a file (.md, .csv, .json, .yaml, .txt) or folder under docs/results/ is in scope, and every
number in it must appear in one of those files (a folder: every such file under it) to the printed
digits of both: '57.2%' matches 57.18, '-39 328' / '−39,328' matches -39327.8, '-1.1e6' matches
-1088846, '-109k' matches -108880. Signs are ignored (prose says "loses 57.2%" of a -57.2 gap).
Not numbers: digits inside identifiers (T1, P3O, seed-0, C_A), inside code spans and link texts,
dates (2026-12-18), clock times (10:20) and cited years (Pardo et al. (2018)).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCE_SUFFIXES = (".md", ".csv", ".json", ".yaml", ".txt")

LINK = re.compile(r"!?\[([^\]]*)\]\(([^)\s]+)\)")
CODE = re.compile(r"`[^`]*`")
DATE_OR_TIME = re.compile(r"\b\d{4}-\d{2}-\d{2}\b|\b\d{1,2}:\d{2}(?::\d{2})?\b|et al\.,? \(?\d{4}\)?")
# prose: 39328, 39 328 (space, thin or narrow no-break space), 39,328, 57.2, 2.7e4, 109k
PROSE_NUMBER = re.compile(
    r"(?<![\w.\u2212-])[-\u2212]?(?P<mant>\d{1,3}(?:[,\u2009\u202f ]\d{3})+(?:\.\d+)?|\d+(?:\.\d+)?)"
    r"(?:e(?P<exp>[+-]?\d+)|(?P<k>k))?(?![\w])")
RANGE_DASH = re.compile(r"(?<=\d)[-\u2013](?=[-\u2212]?\d)")
# tables: -117,127.3 (comma thousands), 2.32e+05, 1e-07, plain decimals
TABLE_NUMBER = re.compile(r"(?<![\w.])(\d{1,3}(?:,\d{3})+(?:\.\d+)?|\d+(?:\.\d+)?)(?:[eE]([+-]?\d+))?")


@dataclass(frozen=True)
class Number:
    """A printed number: its absolute value and half a unit of its last printed digit."""

    text: str
    value: float
    half_unit: float


@dataclass(frozen=True)
class Unit:
    """One paragraph or list item: where it starts (1-based line), its text, its links' targets."""

    doc: Path
    line: int
    text: str
    targets: tuple[str, ...]


def _number(mant: str, exp: str | None, k: bool, text: str) -> Number:
    digits = re.sub(r"[,\u2009\u202f ]", "", mant)
    decimals = len(digits.split(".")[1]) if "." in digits else 0
    scale = 10.0 ** int(exp) if exp else (1000.0 if k else 1.0)
    return Number(text, float(digits) * scale, 0.5 * 10.0 ** -decimals * scale)


def prose_numbers(text: str) -> list[Number]:
    """The numbers of a unit's text (links, code spans, dates and times taken out first)."""
    text = LINK.sub(" ", text)
    text = CODE.sub(" ", text)
    text = DATE_OR_TIME.sub(" ", text)
    text = RANGE_DASH.sub(" ~ ", text)  # 361-364 is a range of two numbers, not 361 and -364
    return [_number(m["mant"], m["exp"], bool(m["k"]), m.group(0)) for m in PROSE_NUMBER.finditer(text)]


# a result file's prose may group thousands with a space (-39 327.8), as the docs' prose does
SPACED_NUMBER = re.compile(r"(?<![\w.,])(\d{1,3}(?:[\u2009\u202f ]\d{3})+(?:\.\d+)?)(?![\w.,]?\d)")


def table_numbers(text: str) -> list[Number]:
    """Every number a result file prints; a space-grouped one also counts as the whole (and as its parts)."""
    plain = [_number(m.group(1).replace(",", ""), m.group(2), False, m.group(0)) for m in TABLE_NUMBER.finditer(text)]
    return plain + [_number(m.group(1), None, False, m.group(0)) for m in SPACED_NUMBER.finditer(text)]


def matches(quoted: Number, printed: Number) -> bool:
    """The printed number has at least the quote's digits and both can be roundings of one value:
    their rounding intervals overlap in more than a point (57.2 supports 57; 57 does not support 57.3,
    nor does 57.2)."""
    if printed.half_unit > quoted.half_unit * (1 + 1e-9):
        return False
    return abs(quoted.value - printed.value) < (quoted.half_unit + printed.half_unit) * (1 - 1e-9)


def units(doc: Path) -> list[Unit]:
    """The paragraphs and list items of a Markdown file, with the targets of their links."""
    out: list[Unit] = []
    cur: list[str] = []
    start, is_item, in_list, fence = 0, False, False, False
    intro: tuple[str, ...] = ()  # the links of the paragraph that introduces the current list

    def flush() -> None:
        nonlocal cur, intro
        if cur:
            text = " ".join(s.strip() for s in cur)
            targets = tuple(m.group(2) for m in LINK.finditer(text))
            if is_item:
                targets += intro
            else:
                intro = targets if text.endswith(":") else ()
            out.append(Unit(doc, start, text, targets))
        cur = []

    for i, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
        stripped = line.strip()
        if stripped.startswith("```"):
            flush()
            fence = not fence
            continue
        if fence:
            continue
        if not stripped:
            flush()
            continue
        if stripped.startswith(("#", "|", "<", "![")) or (not cur and not in_list and line.startswith("    ")):
            flush()
            in_list, intro = False, ()
            continue
        if re.match(r"\s*(?:[-*+]|\d+\.)\s", line):
            flush()
            start, is_item, in_list, cur = i, True, True, [line]
            continue
        if not cur:
            start = i
            is_item = in_list and line.startswith((" ", "\t"))
            in_list = is_item
        cur.append(line)
    flush()
    return out


def sources(doc: Path, target: str, root: Path = ROOT) -> list[Path]:
    """The files under root/docs/results/ a link target names (a folder: its source files), else []."""
    path = target.split("#")[0]
    if not path or "://" in path:
        return []
    resolved = (doc.parent / path).resolve()
    results = (root / "docs" / "results").resolve()
    if not resolved.is_relative_to(results) or not resolved.exists():
        return []
    if resolved.is_dir():
        return sorted(p for p in resolved.rglob("*") if p.is_file() and p.suffix in SOURCE_SUFFIXES)
    return [resolved] if resolved.suffix in SOURCE_SUFFIXES else []


@cache
def _printed(path: Path) -> tuple[Number, ...]:
    return tuple(table_numbers(path.read_text(encoding="utf-8")))


def check_unit(unit: Unit, root: Path = ROOT) -> list[str]:
    """The unit's numbers that none of its linked sources print, as 'doc:line: number ...' messages."""
    files = [f for t in unit.targets for f in sources(unit.doc, t, root)]
    if not files:
        return []
    printed = [n for f in dict.fromkeys(files) for n in _printed(f)]
    rel = unit.doc.relative_to(root) if unit.doc.is_relative_to(root) else unit.doc
    names = ", ".join(str(f.relative_to(root)) if f.is_relative_to(root) else str(f) for f in dict.fromkeys(files))
    if len(names) > 160:
        names = names[:160] + "..."
    excerpt = unit.text[:70] + ("..." if len(unit.text) > 70 else "")
    return [f"{rel}:{unit.line}: {n.text!r} is in none of [{names}] (paragraph {excerpt!r})"
            for n in prose_numbers(unit.text) if not any(matches(n, p) for p in printed)]


def docs() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("doc", docs(), ids=lambda p: str(p.relative_to(ROOT)))
def test_quoted_numbers_are_in_the_linked_results(doc):
    failures = [msg for u in units(doc) for msg in check_unit(u)]
    assert not failures, "numbers quoted beside a link into docs/results/ that the linked files do not hold:\n" + \
        "\n".join(failures)


# ---- the checker itself -------------------------------------------------------------------------


def _toy(tmp_path: Path, prose: str) -> list[str]:
    table = tmp_path / "docs" / "results" / "x" / "table.md"
    table.parent.mkdir(parents=True)
    table.write_text("| row | gap [%] | return | cost |\n|---|---|---|---|\n| PPO | 57.18 | -39327.8 | 117,127.3 |\n"
                     "| PCPO | 2.44 | -1088846.00 | 2.32e+05 |\n| coarse | 12 | | |\n")
    doc = tmp_path / "docs" / "page.md"
    doc.write_text(prose)
    return [msg for u in units(doc) for msg in check_unit(u, tmp_path)]


def test_a_space_grouped_number_in_a_result_file_is_one_number():
    printed = [n.value for n in table_numbers("R_DP = -39 327.8, mean -42 470.4 | 3 x 100 |")]
    assert 39327.8 in printed and 42470.4 in printed
    assert 3100 not in printed  # '3 x 100' is two numbers


def test_checker_accepts_the_printed_digits(tmp_path):
    prose = ("Intro.\n\nPPO loses 57.2% ([table](results/x/table.md)), returns \u221239\u2009328 or -39 328 or\n"
             "-39328 or 39,328, costs 117127 and 1.2e5 and 117k; PCPO -1.1e6, 2.4, 232k, T1 and P3O\n"
             "on 2026-12-18 10:20\n"
             "(Pardo et al. (2018)), range 2.44-2.4.\n")
    assert _toy(tmp_path, prose) == []


def test_checker_fails_on_a_wrong_number_and_names_it(tmp_path):
    prose = ("Intro.\n\nPPO loses 57.3% ([table](results/x/table.md)) and returns -39 340, range 2.44-2.45;\n"
             "the table's 12 does not hold 12.3, nor its 57.18 a 57.3.\n")
    failures = _toy(tmp_path, prose)
    assert len(failures) == 5, failures
    assert failures[0].startswith("docs/page.md:3: '57.3'") and "results/x/table.md" in failures[0]
    assert "'-39 340'" in failures[1] and "'2.45'" in failures[2]
    assert "'12.3'" in failures[3] and "'57.3'" in failures[4]


def test_checker_scope_is_paragraphs_that_link_results(tmp_path):
    # a paragraph without a link into docs/results/ is not checked; a list item inherits the links
    # of the paragraph that introduces its list
    prose = ("Unlinked 12345.\n\nThe numbers ([table](results/x/table.md)):\n\n- PPO 57.2\n- PCPO 99.9\n\n"
             "After the list 777.\n\n```\n[t](results/x/table.md) 888\n```\n")
    failures = _toy(tmp_path, prose)
    assert len(failures) == 1 and failures[0].startswith("docs/page.md:6: '99.9'"), failures
