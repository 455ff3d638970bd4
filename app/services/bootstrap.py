"""First start: migrate, create the admin (one-time password), import the demo patient."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import TextIO

from sqlalchemy import func, select

from app.core.config import Settings
from app.db.migrate import upgrade_to_head
from app.db.models import Patient
from app.db.session import Database
from app.schemas import ProfileExport
from app.security import Principal
from app.services import accounts
from app.services.errors import ServiceError
from app.services.profiles import ProfileService

log = logging.getLogger("kneebrace.app")
DEMO_CLINIC = "Demo clinic"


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


def first_start(
    db: Database, settings: Settings, service: ProfileService, *, stream: TextIO | None = None
) -> None:
    """Idempotent start-up: schema to head, admin on an empty install, demo patient."""
    if db.is_sqlite:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade_to_head(db.engine)
    password = accounts.bootstrap_admin(db, clinic_name=DEMO_CLINIC)
    if password is not None:
        out = stream if stream is not None else sys.stderr
        out.write(
            "\n*** kneebrace first start: created user 'admin' (clinic "
            f"'{DEMO_CLINIC}') with one-time password: {password}\n"
            "*** it is shown only now; change it with: kneebrace users set-password admin\n\n"
        )
        out.flush()
    if settings.import_examples:
        codes = import_examples(db, service, settings.resolved_examples_dir)
        if codes:
            log.info("imported demo patients: %s", ", ".join(codes))
