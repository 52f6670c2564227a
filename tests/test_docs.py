"""The user docs stay readable: a short README, no lab-notebook residue, no dead links.

- README.md has at most 300 lines and one generated headline block.
- README.md and docs/*.md hold no commit-hash-like token (7 to 40 hex digits with at least one
  letter a-f and one digit, standing alone as a word) and no first-person prose.
- Every relative Markdown link in README.md, CHANGELOG.md and docs/*.md names a file that exists,
  and a link with a #fragment names a heading of that file.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
MAX_README_LINES = 300

HASH_LIKE = re.compile(r"\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b", re.IGNORECASE)
# First person singular: "I" as a word (not the I of "I/O"), its contractions, my, me, mine, myself.
FIRST_PERSON = re.compile(
    r"(?<![\w/.-])I(?:['\u2019](?:m|ve|d|ll))?(?![\w/.'\u2019-])|\b(?:my|me|mine|myself)\b", re.IGNORECASE
)
FENCE = re.compile(r"^```.*?^```", re.S | re.M)
CODE_SPAN = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$", re.M)


def _prose(text: str) -> str:
    """Text outside fenced blocks and inline code."""
    return CODE_SPAN.sub(" ", FENCE.sub(" ", text))


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]|\[([^\]]*)\]\([^)]*\)", r"\1", heading).strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    return {_slug(h) for h in HEADING.findall(FENCE.sub(" ", path.read_text()))}


def _first_person_hits(text: str) -> list[str]:
    return [line.strip() for line in _prose(text).splitlines() if FIRST_PERSON.search(line)]


def test_readme_is_short() -> None:
    n = len(README.read_text().splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES}); move detail to docs/"


def test_readme_has_one_headline_block() -> None:
    text = README.read_text()
    assert text.count("<!-- BEGIN headline -->") == 1 and text.count("<!-- END headline -->") == 1, (
        "README.md needs exactly one <!-- BEGIN headline --> ... <!-- END headline --> block (make readme fills it)"
    )
    other = set(re.findall(r"<!-- BEGIN ([\w-]+) -->", text)) - {"headline"}
    assert not other, f"README.md has generated blocks other than the headline: {sorted(other)}"


def test_docs_exist() -> None:
    assert (ROOT / "docs" / "DESIGN.md") in DOCS, "docs/DESIGN.md is missing"


@pytest.mark.parametrize("path", [README, *DOCS], ids=lambda p: str(p.relative_to(ROOT)))
def test_no_commit_hashes(path: Path) -> None:
    hits = sorted(set(HASH_LIKE.findall(path.read_text())))
    assert not hits, f"{path.name} holds commit-hash-like tokens {hits}: history goes in CHANGELOG.md"


@pytest.mark.parametrize("path", [README, *DOCS], ids=lambda p: str(p.relative_to(ROOT)))
def test_no_first_person(path: Path) -> None:
    hits = _first_person_hits(path.read_text())
    assert not hits, f"{path.name} has first-person prose: {hits[:5]}"


@pytest.mark.parametrize("path", [README, ROOT / "CHANGELOG.md", *DOCS], ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path: Path) -> None:
    broken = []
    for target in LINK.findall(_prose(path.read_text())):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
            continue
        file_part, _, fragment = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.exists():
            broken.append(f"{target} (no such file)")
        elif fragment and dest.suffix == ".md" and fragment.lower() not in _anchors(dest):
            broken.append(f"{target} (no heading #{fragment})")
    assert not broken, f"{path.name} has broken links: {broken}"


def test_the_checks_catch_what_they_are_for() -> None:
    assert HASH_LIKE.findall("fixed in b8a626b, see 39c028b.") == ["b8a626b", "39c028b"]
    assert not HASH_LIKE.findall("decade 1234567 feedface 0x04C11DB7 sha256 fp32 2026-12-22")
    assert _first_person_hits("Then I reran the suite.") and _first_person_hits("My figures differ.")
    assert _first_person_hits("I've traced it.") and _first_person_hits("that's how I'm sure")
    assert not _first_person_hits("The loop never waits on I/O. Imports run one way. Item I.")
    assert not _first_person_hits("Run `make I=1` here.\n```\nI ran\n```")
    assert _slug("3.5 Metrics: collisions and group splits") == "35-metrics-collisions-and-group-splits"
    assert _slug("What `make run` shows") == "what-make-run-shows"
