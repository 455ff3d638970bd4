"""First start: migrate, create the admin (one-time password), import the demo patient."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import TextIO

from sqlalchemy import func, select

from app.core.config import Settings
from app.db.migrate import upgrade_to_head
from app.db.models import Patient
from app.db.session import DATA_DIR_MODE, DATA_FILE_MODE, Database
from app.schemas import ProfileExport
from app.security import Principal
from app.services import accounts
from app.services.errors import ServiceError
from app.services.profiles import ProfileService

log = logging.getLogger("kneebrace.app")
DEMO_CLINIC = "Demo clinic"
#: Where the one-time admin password goes when the server has no terminal.
PASSWORD_FILE = "initial-admin-password"


def import_examples(db: Database, service: ProfileService, examples_dir: Path) -> list[str]:
    """Import every ``*.json`` export in ``examples_dir`` into the Demo clinic (once: only while
    no patient exists at all). Returns the imported patient codes."""
    with db.read() as session:
        if int(session.scalar(select(func.count()).select_from(Patient)) or 0) > 0:
            return []
    clinic_id = accounts.get_or_create_clinic(db, DEMO_CLINIC)
    system = Principal(
        user_id=None,
        clinic_id=clinic_id,
        role="admin",
        via="session",
        scope="read-write",
        display_name="first-start",
    )
    imported = []
    for path in sorted(examples_dir.glob("*.json")):
        try:
            document = ProfileExport.model_validate_json(path.read_text(encoding="utf-8"))
            service.import_profile(system, document)
        except (ServiceError, ValueError) as exc:
            log.warning("demo profile %s not imported: %s", path.name, exc)
            continue
        imported.append(document.code)
    return imported


def show_one_time_password(
    settings: Settings, password: str, *, stream: TextIO | None = None
) -> None:
    """Show the first admin password on the terminal only, never in a log.

    On a terminal (``/dev/tty``, or ``stream`` in tests) it is written there. Without one (a
    service, a container) it goes to ``<data_dir>/initial-admin-password`` (mode 0600, read it
    once and delete it) and the log says only where it is."""
    message = (
        "\n*** kneebrace first start: created user 'admin' (clinic "
        f"'{DEMO_CLINIC}') with one-time password: {password}\n"
        "*** it is shown only now; change it with: kneebrace users set-password admin\n\n"
    )
    if stream is not None:
        stream.write(message)
        stream.flush()
        return
    try:
        with open("/dev/tty", "w", encoding="utf-8") as tty:
            tty.write(message)
        return
    except OSError:
        pass  # no controlling terminal
    path = settings.data_dir / PASSWORD_FILE
    settings.data_dir.mkdir(mode=DATA_DIR_MODE, parents=True, exist_ok=True)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, DATA_FILE_MODE)
    with os.fdopen(descriptor, "w", encoding="utf-8") as out:
        out.write(password + "\n")
    log.warning(
        "first start: created user 'admin'; its one-time password is in %s (owner-only; "
        "read it, then delete the file)",
        path,
    )


def first_start(
    db: Database, settings: Settings, service: ProfileService, *, stream: TextIO | None = None
) -> None:
    """Idempotent start-up: schema to head, admin on an empty install, demo patient."""
    if db.is_sqlite:
        settings.data_dir.mkdir(mode=DATA_DIR_MODE, parents=True, exist_ok=True)
        os.chmod(settings.data_dir, DATA_DIR_MODE)
    upgrade_to_head(db.engine)
    password = accounts.bootstrap_admin(db, clinic_name=DEMO_CLINIC)
    if password is not None:
        show_one_time_password(settings, password, stream=stream)
    if settings.import_examples:
        codes = import_examples(db, service, settings.resolved_examples_dir)
        if codes:
            log.info("imported demo patients: %s", ", ".join(codes))
