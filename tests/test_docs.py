"""The docs site covers every public module and every docs page (``make docs`` builds it)."""

from __future__ import annotations

import pkgutil
from pathlib import Path

import kneebrace

ROOT = Path(__file__).resolve().parents[1]


def _nav_pages() -> list[str]:
    text = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    nav = text[text.index("\nnav:") :]
    return [
        line.split(": ", 1)[1].strip() for line in nav.splitlines() if line.strip().endswith(".md")
    ]


def test_every_module_has_a_reference_page_in_the_nav() -> None:
    modules = {"kneebrace"} | {
        m.name
        for m in pkgutil.walk_packages(kneebrace.__path__, "kneebrace.")
        if not m.name.endswith("__main__") and not m.name.startswith("kneebrace.commands")
    }
    pages = {p.stem for p in (ROOT / "docs" / "reference").glob("*.md")}
    assert pages == modules
    for name in modules:
        assert f"::: {name}\n" in (ROOT / "docs" / "reference" / f"{name}.md").read_text()
    assert {f"reference/{m}.md" for m in modules} <= set(_nav_pages())


def test_every_docs_page_is_in_the_nav() -> None:
    pages = {str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md")}
    assert pages == set(_nav_pages())
