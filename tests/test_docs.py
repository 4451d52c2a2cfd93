"""The README stays a front door and every link in the documentation leads somewhere."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
README_MAX_LINES = 300

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")


def pages() -> list[Path]:
    """Every Markdown file a reader can land on: the README, the changelog and the docs pages."""
    return [README, ROOT / "CHANGELOG.md", *sorted(DOCS.glob("*.md"))]


def prose(text: str) -> str:
    """`text` without code blocks and inline code, where brackets are not links."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def links(path: Path) -> list[str]:
    return LINK.findall(prose(path.read_text(encoding="utf-8")))


def anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = INLINE_CODE.sub(lambda m: m.group(0)[1:-1], heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    headings = re.findall(r"^#{1,6} (.+)$", FENCE.sub("", path.read_text(encoding="utf-8")), re.M)
    return {anchor(heading) for heading in headings}


def broken_links(page: Path) -> list[str]:
    """The relative links and images of `page` whose file, or whose heading in a page, does not exist."""
    broken = []
    for target in links(page):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto: - not checked offline
            continue
        file_part, _, fragment = target.partition("#")
        destination = (page.parent / file_part).resolve() if file_part else page
        if not destination.exists():
            broken.append(target)
        elif fragment and destination.suffix == ".md" and fragment not in anchors(destination):
            broken.append(target)
    return broken


def test_readme_is_at_most_300_lines():
    lines = len(README.read_text(encoding="utf-8").splitlines())
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines; move detail into docs/"


def test_readme_links_every_docs_page():
    linked = {(README.parent / target.split("#")[0]).resolve() for target in links(README)}
    unlinked = [page.name for page in sorted(DOCS.glob("*.md")) if page.resolve() not in linked]
    assert not unlinked, f"docs pages the README does not link: {unlinked}"


@pytest.mark.parametrize("page", pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_image_points_to_an_existing_file_and_heading(page: Path):
    assert not broken_links(page), f"{page.name}: links to nothing: {broken_links(page)}"


@pytest.mark.parametrize("page", sorted(DOCS.glob("*.md")), ids=lambda p: p.name)
def test_each_docs_page_opens_with_a_title_and_a_sentence_saying_what_it_is_for(page: Path):
    blocks = [block.strip() for block in page.read_text(encoding="utf-8").split("\n\n") if block.strip()]
    assert blocks[0].startswith("# ") and "\n" not in blocks[0], f"{page.name} must open with one # title"
    first = blocks[1]
    assert first[0].isalpha() and first.rstrip().endswith("."), f"{page.name}: no opening sentence"


def test_the_link_check_notices_a_missing_file_image_or_heading_and_skips_code(tmp_path: Path):
    (tmp_path / "there.md").write_text("# A page\n\n## Some heading\n", encoding="utf-8")
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](there.md#some-heading) ![gone](figures/none.png) [bad](there.md#no-such-heading)\n"
        "[web](https://example.org/x) [gone too](missing.md) [self](#a-title)\n\n# A title\n\n"
        "`[not a link](nowhere.md)`\n```\n[not a link either](nowhere.md)\n```\n",
        encoding="utf-8",
    )
    assert broken_links(page) == ["figures/none.png", "there.md#no-such-heading", "missing.md"]


def test_github_anchors_drop_punctuation_and_code_marks():
    assert anchor("What a run leaves in `runs/<run-id>/`") == "what-a-run-leaves-in-runsrun-id"
    assert anchor("Horizon: what gamma 0.9 allows") == "horizon-what-gamma-09-allows"
