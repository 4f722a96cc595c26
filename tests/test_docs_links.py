"""The documentation's links hold: every relative link (and image) in README.md and
docs/*.md names a file that exists, and every ``#anchor`` - in the page itself or
``page.md#anchor`` - is a heading of the target page under GitHub's slug rules
(lowercase; spaces become '-'; punctuation other than '-' and '_' removed; a repeated
heading gets -1, -2, ...) or an explicit ``<a id="...">``.  Every docs page is reachable
from the README.  Plain Python, no ROS: it runs under Python 3.8 too."""
import glob
import os
import re
from typing import Dict, Iterator, List, Set, Tuple

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = [os.path.join(ROOT, "README.md")] + sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))

FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
CODE_SPAN = re.compile(r"(`+)(.+?)\1")
# [text](target) and ![alt](target); the text may hold one level of brackets.
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HTML_LINK = re.compile(r"<(?:a|img)\b[^>]*?\b(?:href|src)=\"([^\"]+)\"", re.IGNORECASE)
HTML_ANCHOR = re.compile(r"<a\b[^>]*?\b(?:id|name)=\"([^\"]+)\"", re.IGNORECASE)
EXTERNAL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")   # http:, https:, mailto:, ...


def prose_lines(path: str) -> Iterator[Tuple[int, str]]:
    """(line number, line) of a markdown file outside fenced code blocks."""
    fenced = False
    with open(path, encoding="utf-8") as stream:
        for number, line in enumerate(stream, 1):
            if FENCE.match(line):
                fenced = not fenced
                continue
            if not fenced:
                yield number, line.rstrip("\n")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading's text: its rendered text (code spans, emphasis and
    link syntax give their text), lowercased, every character but letters, digits,
    '-', '_' and spaces removed, each space a '-'."""
    text = CODE_SPAN.sub(lambda m: m.group(2), heading)
    text = re.sub(r"!?\[((?:[^\[\]]|\[[^\[\]]*\])*)\]\([^)]*\)", r"\1", text)   # links: their text
    text = re.sub(r"<[^>]+>", "", text)                                         # inline HTML
    return "".join(c for c in text.lower() if c.isalnum() or c in "-_ ").replace(" ", "-")


def anchors(path: str) -> Set[str]:
    """Every anchor of a page: its headings' slugs (repeats numbered as GitHub does) and
    its explicit <a id/name> anchors."""
    found: Set[str] = set()
    seen: Dict[str, int] = {}
    for _, line in prose_lines(path):
        heading = HEADING.match(line)
        if heading:
            base = slug(heading.group(2))
            count = seen.get(base, 0)
            seen[base] = count + 1
            found.add(base if count == 0 else "{}-{}".format(base, count))
        found.update(HTML_ANCHOR.findall(line))
    return found


def links(path: str) -> List[Tuple[int, str]]:
    """(line number, target) of every link and image of a page outside code."""
    out = []
    for number, line in prose_lines(path):
        text = CODE_SPAN.sub("", line)
        out += [(number, target) for target in LINK.findall(text) + HTML_LINK.findall(text)]
    return out


def problems(path: str) -> List[str]:
    """What is wrong with a page's relative links: a missing file, or an anchor that is no
    heading of its target."""
    found = []
    name = os.path.relpath(path, ROOT)
    for number, target in links(path):
        if EXTERNAL.match(target):
            continue
        file_part, _, anchor = target.partition("#")
        resolved = os.path.normpath(os.path.join(os.path.dirname(path), file_part)) if file_part else path
        where = "{}:{}: {}".format(name, number, target)
        if not os.path.exists(resolved):
            found.append(where + ": no such file " + os.path.relpath(resolved, ROOT))
        elif anchor and resolved.endswith(".md") and anchor not in anchors(resolved):
            found.append(where + ": no heading or anchor #{} in {}".format(anchor, os.path.relpath(resolved, ROOT)))
    return found


def test_the_pages_are_found():
    names = {os.path.relpath(page, ROOT) for page in PAGES}
    assert "README.md" in names and len(names) > 5, names


@pytest.mark.parametrize("page", PAGES, ids=[os.path.relpath(page, ROOT) for page in PAGES])
def test_every_relative_link_and_anchor_resolves(page):
    assert problems(page) == []


def test_every_docs_page_is_reachable_from_the_readme():
    reached, todo = set(), [PAGES[0]]
    while todo:
        page = todo.pop()
        if page in reached:
            continue
        reached.add(page)
        for _, target in links(page):
            file_part = target.partition("#")[0]
            if file_part.endswith(".md") and not EXTERNAL.match(target):
                todo.append(os.path.normpath(os.path.join(os.path.dirname(page), file_part)))
    assert sorted(os.path.relpath(p, ROOT) for p in PAGES if p not in reached) == []


@pytest.mark.parametrize("heading, expected", [
    ("Quick start", "quick-start"),
    ("The presets: the thesis's variants, known poses and SLAM", "the-presets-the-thesiss-variants-known-poses-and-slam"),
    ("`node`: the data_handle node: frames, files, rates (nodes/config.py)",
     "node-the-data_handle-node-frames-files-rates-nodesconfigpy"),
    ("`/initialpose`", "initialpose"),
    ("Input validation: what is skipped, counted, refused", "input-validation-what-is-skipped-counted-refused"),
    ("A — B", "a--b"),
    ("[Linked](other.md) **bold** words", "linked-bold-words"),
])
def test_slugs_follow_githubs_rules(heading, expected):
    assert slug(heading) == expected


def test_the_checker_finds_broken_links(tmp_path):
    (tmp_path / "other.md").write_text("# Other page\n\n## A section\n", encoding="utf-8")
    page = tmp_path / "page.md"
    page.write_text("# Page\n\n[ok](other.md#a-section) [ok](#page) [ok](https://example.org/x#y)\n"
                    "[bad](missing.md) [bad](other.md#nothing) [bad](#nowhere)\n"
                    "`[in code](missing.md)`\n```\n[in a fence](missing.md)\n```\n", encoding="utf-8")
    found = problems(str(page))
    assert len(found) == 3, found
    assert "no such file" in found[0] and "#nothing" in found[1] and "#nowhere" in found[2]
