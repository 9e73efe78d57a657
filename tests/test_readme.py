"""The README's pictures are in the repository (made by scripts/readme_figures.py), so a clone shows them."""

from __future__ import annotations

import re

from tests.support import REPO_ROOT


def test_every_picture_the_readme_shows_is_committed() -> None:
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    pictures = re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", text)
    assert len(pictures) >= 3
    missing = [p for p in pictures if not (REPO_ROOT / p).is_file()]
    assert not missing, f"README shows pictures that are not in the repository: {missing}"
