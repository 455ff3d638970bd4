"""Packaging: the science library installs and imports without the product; the product's
commands come from entry points that declare their extra; the public API and ``__all__``."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

import kneebrace
from kneebrace import cli

ROOT = Path(__file__).resolve().parents[1]
PRODUCT_PACKAGES = ("fastapi", "viser", "sqlalchemy", "uvicorn", "pydantic", "alembic", "app")


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_science_modules_import_no_product_package() -> None:
    code = (
        "import sys, kneebrace, kneebrace.simulation, kneebrace.live, kneebrace.gait_import, "
        "kneebrace.calibration, kneebrace.cli, kneebrace.commands.simulate; "
        "kneebrace.default_plant; kneebrace.LiveRun; "
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {PRODUCT_PACKAGES!r}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == "[]", out.stdout


def test_the_install_without_extras_is_the_science_library() -> None:
    project = _pyproject()["project"]
    base = {d.split(">")[0].split("<")[0].split("[")[0].strip() for d in project["dependencies"]}
    assert base == {
        "numpy",
        "numba",
        "llvmlite",
        "scipy",
        "pandas",
        "matplotlib",
        "packaging",
        "c3d",
        "tqdm",
    }
    app = {
        d.split(">")[0].split("<")[0].split("[")[0] for d in project["optional-dependencies"]["app"]
    }
    assert {"fastapi", "viser", "sqlalchemy", "uvicorn", "alembic", "argon2-cffi"} <= app
    assert project["scripts"] == {"kneebrace": "kneebrace.cli:main"}


def test_product_commands_are_entry_points_declaring_the_app_extra() -> None:
    from app.cli import APP_COMMANDS

    declared = _pyproject()["project"]["entry-points"][cli.COMMAND_GROUP]
    installed = {e.name: e for e in metadata.entry_points(group=cli.COMMAND_GROUP)}
    assert set(declared) == set(installed) == set(APP_COMMANDS)
    for name, entry in installed.items():
        assert entry.extras == ["app"], name
        assert entry.load() is APP_COMMANDS[name]
    assert not set(APP_COMMANDS) & set(cli.SCIENCE_COMMANDS)


def test_a_command_whose_extra_is_missing_says_what_to_install(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # Pretend fastapi and viser are not installed: the metadata, not an import, decides.
    present = [
        d
        for d in metadata.distributions()
        if (d.metadata["Name"] or "").lower() not in ("fastapi", "viser")
    ]
    monkeypatch.setattr(cli.metadata, "distributions", lambda: iter(present))
    missing = cli.missing_requirements(["app"])
    assert [m.split(">")[0].split("<")[0] for m in missing] == ["viser", "fastapi"]
    commands = cli.available_commands()
    serve = commands["serve"]
    assert isinstance(serve, cli.UnavailableCommand) and serve.extras == ("app",)
    assert cli.main(["serve", "--port", "8000"], commands) == 2
    message = capsys.readouterr().err
    assert "kneebrace[app]" in message and "pip install 'kneebrace[app]'" in message
    assert "fastapi>=0.110" in message
    assert cli.main(["gait", "--duration", "0.01"], commands) == 0  # science commands still run
    with pytest.raises(SystemExit):
        cli.build_parser(commands).parse_args(["--help"])
    assert "needs kneebrace[app], not installed" in capsys.readouterr().out


def test_with_the_extra_installed_every_requirement_is_met() -> None:
    assert cli.missing_requirements(["app"]) == []
    commands = cli.available_commands()
    assert all(not isinstance(c, cli.UnavailableCommand) for c in commands.values())
    assert list(commands)[: len(cli.SCIENCE_COMMANDS)] == list(cli.SCIENCE_COMMANDS)


def test_the_public_api_is_each_modules_own_object() -> None:
    assert set(kneebrace.__all__) == {"PUBLIC_API", "__version__", *kneebrace.PUBLIC_API}
    for name, module in kneebrace.PUBLIC_API.items():
        assert getattr(kneebrace, name) is getattr(importlib.import_module(module), name), name
    assert kneebrace.__version__ == metadata.version("kneebrace")
    with pytest.raises(AttributeError):
        kneebrace.no_such_name  # noqa: B018
    assert (ROOT / "kneebrace" / "py.typed").exists()


def test_every_module_declares_all_and_defines_it() -> None:
    modules = [
        m.name
        for m in pkgutil.walk_packages(kneebrace.__path__, "kneebrace.")
        if not m.name.endswith("__main__")
    ]
    assert len(modules) > 30
    for name in modules:
        module = importlib.import_module(name)
        assert hasattr(module, "__all__"), name
        for public in module.__all__:
            assert hasattr(module, public), (name, public)


def test_every_data_file_is_package_data() -> None:
    # `pip install .` (not editable) ships only what package-data names: the laxity tables, the
    # thesis's numbers, the experiments' report template and prose, ...
    package = ROOT / "kneebrace"
    patterns = _pyproject()["tool"]["setuptools"]["package-data"]["kneebrace"]
    shipped = {path for pattern in patterns for path in package.glob(pattern)}
    data = {
        p for p in (package / "data").rglob("*") if p.is_file() and "__pycache__" not in p.parts
    }
    assert data <= shipped, sorted(str(p.relative_to(package)) for p in data - shipped)
    assert (package / "data" / "experiments" / "report.md") in shipped
