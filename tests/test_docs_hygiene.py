"""The docs, the presets, the committed records and the code's comments read as a guide, not a lab notebook.

They carry no tracker tags (``issue 12``), no first-person notes and no absolute path of the machine a run
happened on, and every relative link of README.md and docs/ names a file of the repository. README.md's
prose (code blocks, tables and headings left out) keeps its sentences short: none over 40 words, fewer
than 20 on average.
"""

from __future__ import annotations

import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
THIS = Path(__file__).resolve()

ISSUE_TAG = re.compile(r"\bissue ?#?\d", re.I)
FIRST_PERSON = re.compile(
    r"\b(?:we|our|ours|my)\b"
    r"|\bI (?:am|was|did|do|don't|have|had|think|found|ran|measured|saw|tried|could|would|will|can|need|"
    r"used|checked|chose|kept|made|wrote|added|expect|believe|suspect|not|also|then)\b",
    re.I,
)
MACHINE_PATH = re.compile(r"(?<![\w.])/(?:work|tmp|home)/")
RULES = {"an issue tag": ISSUE_TAG, "a first-person note": FIRST_PERSON, "an absolute machine path": MACHINE_PATH}

TEXT_SUFFIXES = {".md", ".csv", ".json", ".jsonl", ".yaml", ".yml", ".txt", ".cff"}
CODE_TREES = ("torchrl_atq", "sota_scripts", "benchmarks", "examples", "tests")


def _text_files() -> list[Path]:
    files = [ROOT / "README.md", ROOT / "CHANGELOG.md", ROOT / "CITATION.cff"]
    for tree in ("docs", "conf", "benchmarks/results"):
        files += sorted(p for p in (ROOT / tree).rglob("*") if p.is_file() and p.suffix in TEXT_SUFFIXES)
    return [p for p in files if p.is_file()]


def _prose_of_code(path: Path) -> list[tuple[int, str]]:
    """The comments and docstrings of a Python file, with their line numbers."""
    out, previous = [], tokenize.NEWLINE
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text(encoding="utf-8")).readline):
        if tok.type == tokenize.COMMENT:
            out.append((tok.start[0], tok.string))
        elif tok.type == tokenize.STRING and previous in (tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT):
            out.append((tok.start[0], tok.string))  # a string standing as a statement: a docstring
        if tok.type not in (tokenize.NL, tokenize.COMMENT):
            previous = tok.type
    return out


def _code_files() -> list[Path]:
    files = (p for tree in CODE_TREES for p in (ROOT / tree).rglob("*.py"))
    return sorted(p for p in files if p.resolve() != THIS and "results" not in p.parts)


def _violations(chunks) -> list[str]:
    found = []
    for where, text in chunks:
        for name, rule in RULES.items():
            for m in rule.finditer(text):
                found.append(f"{where}: {name}: ...{text[max(0, m.start() - 30) : m.end() + 30]!r}...")
    return found


def test_docs_conf_and_records_are_clean():
    chunks = []
    for path in _text_files():
        rel = path.relative_to(ROOT)
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            chunks.append((f"{rel}:{i}", line))
    found = _violations(chunks)
    assert not found, f"{len(found)} lines to clean:\n" + "\n".join(found[:60])


def test_code_comments_and_docstrings_are_clean():
    chunks = [(f"{p.relative_to(ROOT)}:{line}", text) for p in _code_files() for line, text in _prose_of_code(p)]
    found = _violations(chunks)
    assert not found, f"{len(found)} comments or docstrings to clean:\n" + "\n".join(found[:60])


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def test_relative_links_point_to_files():
    broken = []
    for md in _markdown_files():
        text = re.sub(r"```.*?```", "", md.read_text(encoding="utf-8"), flags=re.S)  # links in code are code
        for target in LINK.findall(text):
            if re.match(r"[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
                continue  # a URL, a mail address or an anchor of the same page
            path = target.split("#", 1)[0]
            if not (md.parent / path).exists():
                broken.append(f"{md.relative_to(ROOT)}: ({target})")
    assert not broken, "links to files that do not exist:\n" + "\n".join(broken)


# ------------------------------------------------------------------------------- README sentence lengths
def readme_prose(text: str) -> str:
    """README.md without its code blocks, tables, headings, HTML comments and indented code."""
    text = re.sub(r"```.*?```", "\n", text, flags=re.S)
    text = re.sub(r"<!--.*?-->", "\n", text, flags=re.S)
    kept = []
    for line in text.splitlines():
        if line.startswith(("#", "|", "    ", "\t")) or not line.strip():
            kept.append("\n")  # a paragraph break
        else:
            kept.append(line)
    return "\n".join(kept)


def sentences(prose: str) -> list[list[str]]:
    """Sentences as lists of words: a sentence ends at '.', '!', '?' or ':' before a space, or at a
    paragraph or list-item break; inline code counts as one word, link targets as none."""
    prose = re.sub(r"\]\([^)]*\)", "]", prose)  # a link counts by its text
    prose = re.sub(r"`[^`]*`", "CODE", prose)
    prose = prose.replace("**", "").replace("*", "")  # emphasis marks do not hide a sentence's end
    prose = re.sub(r"\n\s*\n", "\n\n", prose)
    prose = re.sub(r"\n\s*[-*] ", "\n\n", prose)  # each list item is its own sentence
    prose = re.sub(r"\n\s*\d+\. ", "\n\n", prose)
    out = []
    for block in prose.split("\n\n"):
        for s in re.split(r"(?<=[.!?:])\s+(?=[A-Z`*(\[\"0-9])", " ".join(block.split())):
            words = [w for w in s.split() if re.search(r"\w", w)]
            if words:
                out.append(words)
    return out


def test_readme_sentences_are_short():
    found = sentences(readme_prose((ROOT / "README.md").read_text(encoding="utf-8")))
    lengths = [len(s) for s in found]
    assert lengths, "README.md has no prose"
    longest = max(found, key=len)
    assert len(longest) <= 40, f"a README sentence of {len(longest)} words (at most 40): {' '.join(longest)!r}"
    mean = sum(lengths) / len(lengths)
    assert mean < 20, f"README prose averages {mean:.1f} words a sentence over {len(lengths)} sentences (< 20)"


@pytest.mark.parametrize(
    "text, longest",
    [("One two three. Four five: six seven eight.\n\n- a list item\n", 5), ("`a b c` is one word. Yes.", 4)],
)
def test_sentence_counter_counts(text, longest):
    assert max(len(s) for s in sentences(readme_prose(text))) == longest


def test_study_csv_names_runs_under_the_repository_relative_to_it(tmp_path):
    import csv

    from torchrl_atq.analysis import study

    base = {c: "0" for c in study.COLUMNS} | {"env": "X-v0", "algo": "sac", "estimator": "sac", "arm": "sac"}
    inside = base | {"seed": 0, "dir": ROOT / "runs" / "sweep" / "sac_seed0"}
    outside = base | {"seed": 1, "dir": tmp_path / "sweep" / "sac_seed1"}
    study.write_csv(tmp_path / "study.csv", [inside, outside], "X-v0")
    with open(tmp_path / "study.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["run_dir"] for r in rows] == ["runs/sweep/sac_seed0", str(tmp_path / "sweep" / "sac_seed1")]
