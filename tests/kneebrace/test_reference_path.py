"""The plain-Python reference path (``kneebrace.reference_loop`` and
``kneebrace.reference_supervisor``) is an oracle for the tests and the benchmark's baseline only:
nothing that runs a brace imports it (issue 12: one compiled implementation, the reference only
where it is checked against)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = {"kneebrace.reference_loop", "kneebrace.reference_supervisor"}
#: The only modules of the product allowed to import the reference path: the reference itself
#: and ``kneebrace bench``, which times it beside the kernel.
ALLOWED = REFERENCE | {"kneebrace.benchmark"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports (absolute names; ``from kneebrace import x`` gives both)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


PRODUCT = sorted(p for pkg in ("kneebrace", "app") for p in (ROOT / pkg).rglob("*.py"))


def test_the_scan_sees_the_reference_path_and_its_users() -> None:
    """The scan is not vacuous: it finds the product's modules and the benchmark's import."""
    names = {_module_name(p) for p in PRODUCT}
    assert REFERENCE <= names
    assert {"kneebrace.loop", "kneebrace.live", "app.dashboard.session"} <= names
    benchmark = ROOT / "kneebrace" / "benchmark.py"
    assert REFERENCE & _imports(benchmark)


def test_no_product_module_imports_the_reference_path() -> None:
    offenders = [
        str(path.relative_to(ROOT))
        for path in PRODUCT
        if _module_name(path) not in ALLOWED and REFERENCE & _imports(path)
    ]
    assert offenders == []
