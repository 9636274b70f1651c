"""Citations of the project's documents resolve: a ``docs/<name>.md`` cited in the package, the
tests, the scripts or the README exists, and a cited ``section <n>`` is one of its level-2
headings ``## <n>. Title``. Nothing cites the founding brief, which lives outside the
repository."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCANNED = ("sumo_cavoid", "tests", "scripts", "README.md")

# "docs/<name>.md", with "section 3" or "sections 2 and 4" after it; a citation may wrap onto
# a comment's next line, and may name any file under docs/ (a figure)
CITATION = re.compile(
    r"docs/(?P<file>[\w./-]*\w)"
    r"(?:[\s#]+sections?\s+(?P<sections>\d+(?:(?:\s*,\s*|\s+and\s+)\d+)*))?"
)
SECTION_HEADING = re.compile(r"^## (\d+)\. \S", re.MULTILINE)
FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)
OUTSIDE_BRIEF = re.compile(r"\bD[E]SIGN\b")  # spelt so that this file does not match itself


def scanned_files(root: Path) -> list[Path]:
    out = []
    for name in SCANNED:
        path = root / name
        paths = [path] if path.is_file() else sorted(path.rglob("*"))
        out += [p for p in paths if p.is_file() and "__pycache__" not in p.parts]
    return out


def text(path: Path) -> str | None:
    try:
        return path.read_text()
    except UnicodeDecodeError:
        return None  # a binary file cites nothing


def sections(doc: Path) -> set[int]:
    """The numbers of ``doc``'s level-2 headings ``## <n>. Title``, outside code blocks."""
    return {int(n) for n in SECTION_HEADING.findall(FENCE.sub("", doc.read_text()))}


def broken_citations(root: Path) -> list[str]:
    out = []
    for path in scanned_files(root):
        source = text(path)
        if source is None:
            continue
        for m in CITATION.finditer(source):
            where = f"{path.relative_to(root)}:{source.count(chr(10), 0, m.start()) + 1}"
            doc = root / "docs" / m["file"]
            if not doc.is_file():
                out.append(f"{where}: docs/{m['file']} does not exist")
                continue
            if m["sections"]:
                have = sections(doc)
                for n in map(int, re.findall(r"\d+", m["sections"])):
                    if n not in have:
                        out.append(f"{where}: docs/{m['file']} has no '## {n}.' heading")
    return out


def outside_citations(root: Path) -> list[str]:
    out = []
    for path in scanned_files(root):
        source = text(path)
        for number, line in enumerate((source or "").splitlines(), 1):
            if OUTSIDE_BRIEF.search(line):
                out.append(f"{path.relative_to(root)}:{number}: {line.strip()}")
    return out


def test_cited_documents_and_sections_exist():
    assert broken_citations(ROOT) == []


def test_nothing_cites_the_brief_outside_the_repository():
    assert outside_citations(ROOT) == []


def test_checker_on_a_synthetic_tree(tmp_path):
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "method.md").write_text(
        "# Method\n\n## 1. Spacing\n\n### 2. Not a section\n\n```\n## 3. In a code block\n```\n"
        "\n## 4. Planner\n##5. No space\n## 6 No dot\n"
    )
    (docs / "fig.png").write_bytes(b"\x89PNG")
    package = tmp_path / "sumo_cavoid"
    package.mkdir()
    d = "docs"  # the citations below are assembled so that this file cites nothing itself
    (package / "a.py").write_text(
        f"# {d}/method.md section 1 and {d}/method.md sections 1 and 4 hold\n"
        f"# as {d}/method.md\n# section 4 says; see {d}/fig.png and ``{d}/method.md``.\n"
    )
    (package / "b.py").write_text(
        f"x = 1  # {d}/method.md section 2\n"
        f"# {d}/method.md section 3, {d}/method.md sections 4, 5\n"
        f"# {d}/method.md section 6; {d}/missing.md; {d}/missing.md section 1\n"
        f"# as {d}/method.md\n# section 7 says\n"
    )
    (package / "blob.bin").write_bytes(f"\xff\xfe {d}/missing.md".encode("latin-1"))
    (tmp_path / "README.md").write_text(f"See [it]({d}/method.md) and {d}/gone.png.\n")
    assert broken_citations(tmp_path) == [
        f"sumo_cavoid/b.py:1: {d}/method.md has no '## 2.' heading",
        f"sumo_cavoid/b.py:2: {d}/method.md has no '## 3.' heading",
        f"sumo_cavoid/b.py:2: {d}/method.md has no '## 5.' heading",
        f"sumo_cavoid/b.py:3: {d}/method.md has no '## 6.' heading",
        f"sumo_cavoid/b.py:3: {d}/missing.md does not exist",
        f"sumo_cavoid/b.py:3: {d}/missing.md does not exist",
        f"sumo_cavoid/b.py:4: {d}/method.md has no '## 7.' heading",
        f"README.md:1: {d}/gone.png does not exist",
    ]
    brief = "D" + "ESIGN"
    (package / "c.py").write_text(f'"""As the {brief} brief says."""\nDESIGNS = 1\n')
    assert outside_citations(tmp_path) == [f'sumo_cavoid/c.py:1: """As the {brief} brief says."""']
