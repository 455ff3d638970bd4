"""``kneebrace users`` and ``kneebrace apikeys`` against a data dir in tmp_path."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from kneebrace.cli import main


def test_users_and_apikeys_commands(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("KNEEBRACE_DATA_DIR", str(tmp_path))
    assert main(["users", "add-clinic", "Clinic A"]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO("a long enough password\n"))
    assert main(["users", "add", "dr_who", "--clinic", "Clinic A", "--password-stdin"]) == 0
    assert main(["users", "add", "dr_x", "--clinic", "No such clinic", "--password-stdin"]) == 1
    assert main(["users", "disable", "dr_who"]) == 0
    assert main(["users", "list"]) == 0
    assert "dr_who" in capsys.readouterr().out.split("disabled")[0]
    assert (
        main(["apikeys", "create", "--clinic", "Clinic A", "--name", "ehr", "--scope", "read"]) == 0
    )
    key = capsys.readouterr().out.strip().splitlines()[-1]
    assert key.startswith("kb_") and len(key) > 40
    assert main(["apikeys", "list"]) == 0
    listing = capsys.readouterr().out
    assert key not in listing and "active" in listing
    assert main(["apikeys", "revoke", "1"]) == 0
    assert main(["apikeys", "list"]) == 0
    assert "revoked" in capsys.readouterr().out
    assert list(tmp_path.glob("kneebrace.sqlite3"))
