"""The service's one settings object, read from the environment (prefix ``MFBO_``).

With no configuration at all the service runs on an embedded default: a SQLite file for the
database and kombu's SQLAlchemy transport on a second SQLite file as the Celery broker, so that
nothing has to be installed. Production sets ``DATABASE_URL=postgresql+psycopg://...`` and
``BROKER_URL=redis://...`` (the plain names are accepted as well as ``MFBO_DATABASE_URL`` /
``MFBO_BROKER_URL``).
"""

from __future__ import annotations

import importlib.util
import string
from functools import lru_cache
from pathlib import Path

from pydantic import AliasChoices, Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: Placeholders that the LES command template may (and for some, must) use.
LES_TEMPLATE_FIELDS = frozenset({"ranks", "threads", "python", "case", "yaw", "yaws", "out"})
LES_TEMPLATE_REQUIRED = frozenset({"case", "out"})

_DATABASE_SCHEMES = ("sqlite", "postgresql")
_BROKER_SCHEMES = ("sqla+sqlite", "sqla+postgresql", "redis", "rediss", "memory", "amqp")


class Settings(BaseSettings):
    """Every setting of the service, the workers and the CLI.

    Attributes:
        database_url: SQLAlchemy URL of the database (the source of truth).
        broker_url: Celery broker URL (the broker only wakes workers).
        broker_key_prefix: Redis only: a prefix of every broker key, so that several
            deployments (or test runs) can share one Redis database without sharing queues.
        lease_s: lease of a claimed FLORIS/external evaluation [s]; a row whose lease
            expires is taken over or re-queued.
        les_lease_s: lease of a launched LES run [s]; renewed by every harvest pass.
        heartbeat_s: how often a worker renews its lease [s]; must be under the leases.
        max_attempts: claims of one evaluation before it is marked failed.
        requeue_after_s: a queued evaluation whose message is older than this is re-sent by
            the reconcile pass [s].
        reconcile_interval_s: period of the reconcile pass (Celery beat) [s].
        harvest_interval_s: period of the LES harvest pass (Celery beat) [s].
        task_time_limit_s: hard time limit of one Celery task [s].
        broker_visibility_timeout_s: Redis only: a message taken and not acknowledged within
            this long is delivered again [s] (kombu's ``visibility_timeout``). Claims in the
            database make a second delivery harmless: no evaluation runs twice at once.
        les_time_limit_s: wall-clock limit of one LES run [s] (a fidelity's
            ``options.time_limit_s`` overrides it); the harvest pass kills a run past it and
            its evaluations fail with that reason (then retry as ``max_attempts`` allows).
        les_command: command template of one LES run; placeholders ``{ranks}``,
            ``{threads}``, ``{python}``, ``{case}``, ``{yaws}`` (one ``--yaw=DEG,DEG,...`` per yaw set of
            the run's batch) or ``{yaw}`` (one set only: comma separated degrees), ``{out}``.
        les_ranks: MPI ranks of one LES run (``{ranks}``).
        les_max_ranks: most ranks a study's LES fidelity may ask for (``options.ranks``).
        les_threads: threads of each rank (``{threads}``, and ``OMP_NUM_THREADS`` in the run's
            environment): one by default, the MPI convention, so that ranks never compete for
            cores; a run uses ranks x threads cores.
        les_max_threads: most threads per rank a study's LES fidelity may ask for
            (``options.threads``).
        les_run_dir: folder under which every LES run gets its own folder.
        les_precursor_dir: the precursor cache shared by every LES run whose case file gives
            a relative ``inflow.precursor.cache_dir`` (resolved from the worker's working
            directory; ``var/precursors``, the benchmarks' cache, by default).
        les_case_dir: the LES case registry: a study's LES fidelity names a case by id
            (``case: two_turbines_d8``), read from ``<les_case_dir>/<id>.yaml``; never a path
            from a request. Default: the case files shipped with ``les_solver``.
        beat_schedule_path: where Celery beat keeps its schedule state.
        local_key_path: the embedded default's admin key, written at the first start.
        max_body_bytes: largest request body the API reads [bytes] (413 above).
        max_extra_bytes: largest ``extra`` a result (or ``progress`` a heartbeat) may carry, as
            JSON [bytes] (413 above).
        sql_echo: log every SQL statement.
    """

    model_config = SettingsConfigDict(env_prefix="MFBO_", extra="ignore", frozen=True)

    database_url: str = Field(
        default="sqlite:///var/mfbo.sqlite3",
        validation_alias=AliasChoices("MFBO_DATABASE_URL", "DATABASE_URL", "database_url"),
    )
    broker_url: str = Field(
        default="sqla+sqlite:///var/broker.sqlite3",
        validation_alias=AliasChoices("MFBO_BROKER_URL", "BROKER_URL", "broker_url"),
    )
    broker_key_prefix: str = Field(default="", max_length=100, pattern=r"^[A-Za-z0-9_.:-]*$")
    lease_s: float = Field(default=120.0, gt=0, le=7 * 24 * 3600)
    les_lease_s: float = Field(default=900.0, gt=0, le=7 * 24 * 3600)
    heartbeat_s: float = Field(default=30.0, gt=0)
    max_attempts: int = Field(default=3, ge=1, le=100)
    requeue_after_s: float = Field(default=60.0, gt=0)
    reconcile_interval_s: float = Field(default=15.0, gt=0)
    harvest_interval_s: float = Field(default=10.0, gt=0)
    task_time_limit_s: float = Field(default=600.0, gt=0)
    broker_visibility_timeout_s: float = Field(default=3600.0, gt=0, le=30 * 24 * 3600)
    les_time_limit_s: float = Field(default=48 * 3600.0, gt=0, le=90 * 24 * 3600)
    les_command: str = (
        "mpirun -n {ranks} {python} -m les_solver run {case} {yaws} --out {out} --dtype float32"
        " --threads {threads}"
    )
    les_ranks: int = Field(default=1, ge=1, le=100_000)
    les_max_ranks: int = Field(default=1024, ge=1, le=1_000_000)
    les_threads: int = Field(default=1, ge=1, le=1024)
    les_max_threads: int = Field(default=256, ge=1, le=1024)
    les_run_dir: Path = Path("var/les_runs")
    les_precursor_dir: Path = Path("var/precursors")
    les_case_dir: Path = Field(default_factory=lambda: _shipped_les_cases())
    beat_schedule_path: Path = Path("var/celerybeat-schedule")
    local_key_path: Path = Path("var/api-key")
    max_body_bytes: int = Field(default=1_000_000, ge=1_000, le=100_000_000)
    max_extra_bytes: int = Field(default=64_000, ge=100, le=10_000_000)
    sql_echo: bool = False

    @field_validator("database_url")
    @classmethod
    def _check_database_url(cls, value: str) -> str:
        scheme = value.split(":", 1)[0].split("+", 1)[0]
        if "://" not in value or scheme not in _DATABASE_SCHEMES:
            raise ValueError(
                f"MFBO_DATABASE_URL / DATABASE_URL {value!r} is not a supported database URL; "
                "expected sqlite:///PATH or postgresql+psycopg://USER@HOST:PORT/DB"
            )
        if value.startswith("postgres://") or value.startswith("postgresql://"):
            # SQLAlchemy would pick psycopg2, which is not installed: use psycopg 3.
            value = "postgresql+psycopg://" + value.split("://", 1)[1]
        return value

    @field_validator("broker_url")
    @classmethod
    def _check_broker_url(cls, value: str) -> str:
        scheme = value.split("://", 1)[0]
        if "://" not in value or scheme not in _BROKER_SCHEMES:
            raise ValueError(
                f"MFBO_BROKER_URL / BROKER_URL {value!r} is not a supported broker URL; "
                f"expected a scheme among {', '.join(_BROKER_SCHEMES)} "
                "(e.g. redis://HOST:6379/0 or sqla+sqlite:///var/broker.sqlite3)"
            )
        return value

    @field_validator("les_command")
    @classmethod
    def _check_les_command(cls, value: str) -> str:
        try:
            used = {name for _, name, _, _ in string.Formatter().parse(value) if name is not None}
        except ValueError as exc:
            raise ValueError(f"MFBO_LES_COMMAND {value!r} is not a valid template: {exc}") from exc
        unknown = used - LES_TEMPLATE_FIELDS
        missing = LES_TEMPLATE_REQUIRED - used
        if not used & {"yaw", "yaws"}:
            missing = missing | {"yaws"}
        if unknown or missing:
            raise ValueError(
                f"MFBO_LES_COMMAND {value!r}: "
                + (f"unknown placeholders {sorted(unknown)}; " if unknown else "")
                + (f"missing placeholders {sorted(missing)}; " if missing else "")
                + f"allowed: {sorted(LES_TEMPLATE_FIELDS)}, required: {sorted(LES_TEMPLATE_REQUIRED)}"
            )
        return value

    @model_validator(mode="after")
    def _check_heartbeat_under_leases(self) -> Settings:
        if self.heartbeat_s >= min(self.lease_s, self.les_lease_s):
            raise ValueError(
                f"MFBO_HEARTBEAT_S ({self.heartbeat_s} s) must be shorter than the leases "
                f"(MFBO_LEASE_S {self.lease_s} s, MFBO_LES_LEASE_S {self.les_lease_s} s), "
                "or leases expire between heartbeats"
            )
        if self.harvest_interval_s >= self.les_lease_s:
            raise ValueError(
                f"MFBO_HARVEST_INTERVAL_S ({self.harvest_interval_s} s) must be shorter than "
                f"MFBO_LES_LEASE_S ({self.les_lease_s} s): harvesting renews LES leases"
            )
        return self

    @property
    def is_sqlite(self) -> bool:
        """Whether the database is a SQLite file (the embedded default)."""
        return self.database_url.startswith("sqlite")


def _shipped_les_cases() -> Path:
    """``les_solver/examples`` of the installed solver, found without importing it."""
    found = importlib.util.find_spec("les_solver")
    if found is None or not found.submodule_search_locations:
        return Path("les_solver/examples")
    return Path(next(iter(found.submodule_search_locations))) / "examples"


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment.

    Tests that change the environment call ``get_settings.cache_clear()``.
    """
    return Settings()
