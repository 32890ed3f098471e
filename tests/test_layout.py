"""The package's text is self-contained: no docstring or comment points at a file outside the repository."""

import pathlib
import re

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "dualoutlier_jax"


def test_no_citation_of_files_outside_the_repository():
    """``NOTES.md`` lives beside the repository, not in it: a reader of the installed package cannot follow it."""
    cited = [
        f"{path.relative_to(PACKAGE.parent)}:{n}"
        for path in sorted(PACKAGE.rglob("*.py"))
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if re.search(r"\bNOTES\b", line)
    ]
    assert not cited, f"cites NOTES, which is outside the repository: {cited}"


def test_modules_stay_under_500_lines():
    """One job per module, a few hundred lines each: none over 500 (issue 33's rule)."""
    long = {
        str(p.relative_to(PACKAGE.parent)): n
        for p in PACKAGE.rglob("*.py")
        if (n := len(p.read_text().splitlines())) > 500
    }
    assert not long, f"modules over 500 lines: {long}"
