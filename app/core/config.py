"""The one settings object of the product (env prefix ``KNEEBRACE_``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

#: The repository's data directory (``patient_profiles/``); the database lives here by default.
DEFAULT_DATA_DIR = Path(__file__).resolve().parents[2] / "patient_profiles"


class Settings(BaseSettings):
    """Runtime configuration; every field can be set as ``KNEEBRACE_<FIELD>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="KNEEBRACE_", frozen=True)

    data_dir: Path = Field(
        default=DEFAULT_DATA_DIR, description="directory holding the SQLite database (git-ignored)"
    )
    database_url: str | None = Field(
        default=None,
        description="SQLAlchemy URL; unset means SQLite at <data_dir>/kneebrace.sqlite3. "
        "postgresql+psycopg://... selects PostgreSQL",
    )
    examples_dir: Path | None = Field(
        default=None,
        description="demo profiles imported on first start; unset means <data_dir>/examples, "
        "falling back to the repository's patient_profiles/examples",
    )
    import_examples: bool = Field(
        default=True, description="import the demo patient on first start"
    )
    max_upload_bytes: int = Field(
        default=1024 * 1024, ge=1024, le=64 * 1024 * 1024, description="upload size limit in bytes"
    )
    session_idle_timeout_s: float = Field(
        default=30 * 60, gt=0, le=7 * 24 * 3600, description="browser session idle timeout in s"
    )
    session_cookie_name: str = Field(default="kneebrace_session", pattern=r"^[A-Za-z0-9_]{1,64}$")
    cookie_secure: bool = Field(
        default=False, description="mark the session cookie Secure (HTTPS only)"
    )
    allowed_origins: Annotated[tuple[str, ...], NoDecode] = Field(
        default=("http://127.0.0.1:8000", "http://localhost:8000"),
        description="origins allowed on cookie-authenticated state-changing requests",
    )
    login_max_failures: int = Field(default=5, ge=1, le=100, description="failures before lockout")
    login_lockout_s: float = Field(
        default=300.0, ge=0, le=86400, description="lockout duration in s"
    )
    sqlite_busy_timeout_ms: int = Field(default=10_000, ge=0, le=600_000)
    dashboard: bool = Field(default=True, description="mount the viser dashboard (app.dashboard)")
    simulation_workers: int = Field(
        default=1, ge=1, le=8, description="background simulation threads"
    )

    @field_validator("allowed_origins", mode="before")
    @classmethod
    def _split_origins(cls, value: object) -> object:
        if isinstance(value, str):
            return tuple(o.strip().rstrip("/") for o in value.split(",") if o.strip())
        return value

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'kneebrace.sqlite3').as_posix()}"

    @property
    def resolved_examples_dir(self) -> Path:
        if self.examples_dir is not None:
            return self.examples_dir
        local = self.data_dir / "examples"
        return local if local.is_dir() else DEFAULT_DATA_DIR / "examples"
