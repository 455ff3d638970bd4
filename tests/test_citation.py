"""CITATION.cff and the CHANGELOG agree with the one version source; the README's example runs."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from kneebrace import __version__

ROOT = Path(__file__).resolve().parents[1]


def test_citation_version_is_the_package_version() -> None:
    text = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    match = re.search(r'^version: "([^"]+)"$', text, re.M)
    assert match is not None
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert match.group(1) == pyproject == __version__
    assert "Control of Soft Robotic Knee Brace Treating ACL Lesion Using Iterative Learning" in text
    assert "University of Twente" in text and "year: 2021" in text


def test_changelog_names_the_current_release_line() -> None:
    text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    released = __version__.split(".dev")[0]
    assert f"## {released} (unreleased)" in text or f"## {released} (" in text
    assert "## 0.1.0 (" in text


def test_the_readme_python_example_runs() -> None:
    # Every ```python block of the README, in order, in one namespace; the block ends with
    # asserts on what it computed.
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"^```python\n(.*?)^```", text, re.M | re.S)
    assert blocks, "the README has no python example"
    namespace: dict[str, object] = {}
    for block in blocks:
        exec(compile(block, "README.md", "exec"), namespace)  # noqa: S102
    assert "result" in namespace
