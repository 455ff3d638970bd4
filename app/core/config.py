"""The one settings object of the product (env prefix ``KNEEBRACE_``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

#: The repository's data directory (``patient_profiles/``); the database lives here by default.
DEFAULT_DATA_DIR = Path(__file__).resolve().parents[2] / "patient_profiles"
#: Names of this machine's loopback interface (the default Host allow-list).
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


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
    session_max_age_s: float = Field(
        default=12 * 3600,
        gt=0,
        le=30 * 24 * 3600,
        description="absolute browser session lifetime in s (from sign-in, activity or not)",
    )
    session_cookie_name: str = Field(default="kneebrace_session", pattern=r"^[A-Za-z0-9_]{1,64}$")
    cookie_secure: bool = Field(
        default=False, description="mark the session cookie Secure (HTTPS only)"
    )
    host: str = Field(
        default="127.0.0.1",
        description="address `kneebrace serve` binds (the command sets it); the default allowed "
        "origins and hosts are derived from it and from port",
    )
    port: int = Field(default=8000, ge=1, le=65535, description="port `kneebrace serve` binds")
    allowed_origins: Annotated[tuple[str, ...], NoDecode] = Field(
        default=(),
        description="origins allowed on cookie-authenticated state-changing requests "
        "(comma-separated); empty means the served address: http://127.0.0.1:<port> and "
        "http://localhost:<port> (plus http://<host>:<port> for a named host)",
    )
    allowed_hosts: Annotated[tuple[str, ...], NoDecode] = Field(
        default=(),
        description="Host header allow-list (comma-separated, no port; '*.example.org' "
        "wildcards); empty means 127.0.0.1, localhost and ::1 (plus host for a named host)",
    )
    login_max_failures: int = Field(default=5, ge=1, le=100, description="failures before lockout")
    login_lockout_s: float = Field(
        default=300.0, ge=0, le=86400, description="lockout duration in s"
    )
    login_rate_per_minute: int = Field(
        default=10, ge=1, le=10_000, description="login attempts per client address per minute"
    )
    sqlite_busy_timeout_ms: int = Field(default=10_000, ge=0, le=600_000)
    dashboard: bool = Field(default=True, description="mount the viser dashboard (app.dashboard)")
    simulation_workers: int = Field(
        default=1,
        ge=1,
        le=8,
        description="worker processes for simulations (jobs and synchronous) and reports",
    )
    simulation_queue_limit: int = Field(
        default=8, ge=1, le=1000, description="simulations/reports queued or running at once"
    )
    simulation_clinic_quota: int = Field(
        default=3, ge=1, le=1000, description="of those, at most this many per clinic"
    )

    @field_validator("allowed_origins", "allowed_hosts", mode="before")
    @classmethod
    def _split_origins(cls, value: object) -> object:
        if isinstance(value, str):
            return tuple(o.strip().rstrip("/") for o in value.split(",") if o.strip())
        return value

    @property
    def _named_host(self) -> str | None:
        """The bound host if it names one machine (not loopback, not every interface)."""
        host = self.host.strip("[]").lower()
        if host in LOOPBACK_HOSTS or host in ("0.0.0.0", "::", ""):
            return None
        return host

    @property
    def resolved_allowed_origins(self) -> tuple[str, ...]:
        """``allowed_origins``, or the origins of the served address."""
        if self.allowed_origins:
            return self.allowed_origins
        hosts = ["127.0.0.1", "localhost"]
        if self._named_host is not None:
            hosts.append(self._named_host)
        return tuple(f"http://{h}:{self.port}" for h in hosts)

    @property
    def resolved_allowed_hosts(self) -> tuple[str, ...]:
        """``allowed_hosts``, or the loopback names plus a named bound host."""
        if self.allowed_hosts:
            return self.allowed_hosts
        named = () if self._named_host is None else (self._named_host,)
        return (*LOOPBACK_HOSTS, *named)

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
