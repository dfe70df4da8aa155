"""The README stays a newcomer's ten minutes, and every file it or the docs point to exists."""

from __future__ import annotations

import re

from tests.helpers import ROOT

README = ROOT / "README.md"
#: A path the README or a doc names: a file with an extension under one of the repository's directories.
PATH = re.compile(r"(?<![\w/.-])((?:docs|schemas|services|deploy|sarl|tests|examples|results)/[\w./<>-]*\w\.\w+)")


def test_the_readme_is_at_most_250_lines():
    assert len(README.read_text().splitlines()) <= 250


def test_every_path_the_readme_and_the_docs_name_exists():
    missing = []
    for doc in [README, *sorted((ROOT / "docs").glob("*.md"))]:
        for path in set(PATH.findall(doc.read_text())):
            if "<" not in path and "*" not in path and not (ROOT / path).exists():
                missing.append(f"{doc.relative_to(ROOT)}: {path}")
    assert not missing, "\n".join(sorted(missing))


def test_the_readme_shows_the_demos_learning_curve():
    image = re.search(r"!\[[^\]]*\]\(([^)]+\.png)\)", README.read_text())
    assert image and (ROOT / image.group(1)).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
