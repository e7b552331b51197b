"""The fenced code blocks of the README and the docs site (docs/**/*.md) that the tests run: a block is
found by a marker it contains, wherever it lives, and must be the only one that holds it (the same
block shown on two pages counts once)."""

import re
from pathlib import Path

ROOT = Path(__file__).parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def blocks(lang: str) -> list:
    """Every ```lang block of the README and the docs, with the page it is on: [(page, code)]."""
    found = []
    for page in PAGES:
        if "_build" not in page.parts:
            found += [(page, b) for b in re.findall(rf"```{lang}\n(.*?)```", page.read_text(), re.S)]
    return found


def block(lang: str, marker: str) -> str:
    """The one ```lang block (README or docs) that contains `marker`."""
    codes = {code for _, code in blocks(lang) if marker in code}
    assert len(codes) == 1, f"{marker!r} is in {len(codes)} different {lang} blocks (README.md, docs/)"
    return codes.pop()
