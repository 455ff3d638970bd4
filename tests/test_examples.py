"""Every script in examples/ runs with ``--fast`` and returns what it printed; every code cell of
the docs' notebook runs (with a short run length). A broken public API breaks these first."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCRIPTS = sorted(EXAMPLES.glob("[0-9][0-9]_*.py"))
NOTEBOOK = EXAMPLES / "getting_started.ipynb"


def test_the_examples_are_found() -> None:
    assert [p.name[:2] for p in SCRIPTS] == [f"{i:02d}" for i in range(1, len(SCRIPTS) + 1)]
    assert len(SCRIPTS) >= 6


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_example_runs_fast(script: Path, tmp_path: Path) -> None:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, str(script), "--fast", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "%" in done.stdout or "samples" in done.stdout, done.stdout
    assert "Traceback" not in done.stderr
    # figures and tables the script says it wrote are there
    for written in tmp_path.iterdir():
        assert written.stat().st_size > 0, written


def _code_cells(notebook: Path) -> list[str]:
    cells = json.loads(notebook.read_text())["cells"]
    return ["".join(c["source"]) for c in cells if c["cell_type"] == "code"]


def test_the_notebook_runs(tmp_path: Path) -> None:
    """Each code cell in order in one namespace, IPython magics dropped, the ``parameters``
    cell's run length shortened (the saved outputs came from ``make notebook``)."""
    namespace: dict[str, object] = {}
    cells = _code_cells(NOTEBOOK)
    for source in cells:
        code = "\n".join(line for line in source.splitlines() if not line.startswith("%"))
        exec(compile(code, f"{NOTEBOOK.name}", "exec"), namespace)
        if "DURATION_S" in namespace and namespace["DURATION_S"] != 4.0:
            namespace["DURATION_S"] = 4.0
    summary = namespace["summary"]
    assert summary.duration_s == 4.0  # type: ignore[attr-defined]
    assert -1000.0 < summary.recovery_ap_pct < 100.0  # type: ignore[attr-defined]


def test_the_notebook_was_saved_with_its_outputs() -> None:
    """The docs show the notebook as saved: every code cell has run (in order) and the figures
    are images."""
    cells = [c for c in json.loads(NOTEBOOK.read_text())["cells"] if c["cell_type"] == "code"]
    counts = [c["execution_count"] for c in cells]
    assert counts == list(range(1, len(cells) + 1)), counts
    images = [o for c in cells for o in c["outputs"] if "image/png" in o.get("data", {})]
    assert len(images) >= 2
