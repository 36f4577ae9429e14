"""API keys: making them, checking them, and the embedded default's local key.

A key is ``mfbo_`` plus 43 characters of ``secrets.token_urlsafe(32)`` (256 random bits). The
database keeps only its SHA-256 digest (:class:`service.models.ApiKey`); the key itself is
shown once, when it is made. Requests carry it as ``Authorization: Bearer <key>`` (or
``X-API-Key: <key>``); :func:`authenticate` turns it into the :class:`Principal` the API
checks scopes and ownership against.

The embedded default (SQLite, one machine) needs no set-up: the first ``mfbo serve`` /
``mfbo up`` on a database without keys makes an admin key and writes it to
``Settings.local_key_path`` (mode 0600);
the client and the CLI read it from there when no key is given, so ``make demo`` stays one
command. A production deployment makes its keys with ``mfbo keys create``.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.models import ApiKey, KeyScope, utcnow

KEY_PREFIX = "mfbo_"


@dataclass(frozen=True)
class Principal:
    """Who a request is: the key's id and name, the user it acts for, and its scope."""

    key_id: int
    name: str
    owner: str
    scope: KeyScope

    @property
    def is_admin(self) -> bool:
        return self.scope == KeyScope.ADMIN

    def worker_identity(self, worker: str) -> str:
        """The lease holder a claim of this key records: leases are bound to the key that
        took them, so another key cannot heartbeat or report in the same worker's name."""
        return f"{self.name}/{worker}"


def digest(key: str) -> str:
    """The stored form of a key (hex SHA-256)."""
    return hashlib.sha256(key.encode()).hexdigest()


def create_key(
    session: Session, *, scope: KeyScope | str, owner: str, name: str | None = None
) -> tuple[ApiKey, str]:
    """Make a key; returns its row and the key itself (shown once, never stored).

    Args:
        scope: ``user``, ``worker`` or ``admin``.
        owner: the user it acts for (a user key sees this owner's studies only).
        name: how it is listed and how its claims are labelled (default: ``owner-scope-N``).
    """
    scope = KeyScope(scope)
    key = KEY_PREFIX + secrets.token_urlsafe(32)
    row = ApiKey(
        name=name or f"{owner}-{scope.value}-{secrets.token_hex(3)}",
        owner=owner,
        scope=scope,
        digest=digest(key),
        prefix=key[: len(KEY_PREFIX) + 6],
    )
    session.add(row)
    session.flush()
    return row, key


def authenticate(session: Session, key: str) -> Principal | None:
    """The principal of a key, or None if it is unknown or revoked."""
    wanted = digest(key)
    row = session.scalars(select(ApiKey).where(ApiKey.digest == wanted)).first()
    # The lookup is by digest (an index); compare_digest keeps the last step constant-time.
    if row is None or row.revoked_at is not None or not hmac.compare_digest(row.digest, wanted):
        return None
    return Principal(key_id=row.id, name=row.name, owner=row.owner, scope=KeyScope(row.scope))


def revoke_key(session: Session, key_id: int) -> ApiKey | None:
    """Revoke a key (it stops working at once); None if no key has this id."""
    row = session.get(ApiKey, key_id)
    if row is not None and row.revoked_at is None:
        row.revoked_at = utcnow()
        session.flush()
    return row


def ensure_local_key(session: Session, path: Path) -> str | None:
    """The embedded default's first start: while the database has no key at all, make an
    admin key for the local user and write it to ``path`` (mode 0600; a file left there by
    an earlier, deleted database is replaced: no key of it can be valid here).

    Returns:
        The key when one was made now, else None.
    """
    if session.scalar(select(ApiKey.id).limit(1)) is not None:
        return None
    _, key = create_key(session, scope=KeyScope.ADMIN, owner="local", name="local-admin")
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(descriptor, 0o600)  # an existing file keeps its mode through O_CREAT
    with os.fdopen(descriptor, "w") as out:
        out.write(key + "\n")
    return key


def read_key_file(path: Path) -> str | None:
    """A key written by :func:`ensure_local_key` (None if there is no readable one)."""
    try:
        key = path.read_text().strip()
    except OSError:
        return None
    return key or None
