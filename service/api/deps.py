"""Request dependencies: the database session that owns the request's transaction.

The session commits when the endpoint returns and rolls back when it raises. Work that must
only happen once the rows are durable (sending Celery messages) is registered with
:func:`after_commit` and runs right after the commit succeeds, before the answer is sent: a
worker woken by the message always finds the rows, and a failed commit sends nothing.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Callable, Iterator
from typing import Annotated

from fastapi import Depends, Request
from fastapi.concurrency import run_in_threadpool
from sqlalchemy.orm import Session

from service.api.errors import Forbidden, Unauthorized
from service.auth import Principal, authenticate
from service.models import KeyScope
from service.settings import Settings

logger = logging.getLogger(__name__)
_AFTER_COMMIT = "mfbo_after_commit"


def after_commit(session: Session, action: Callable[[], object]) -> None:
    """Run ``action()`` once the session's transaction has committed (never on rollback)."""
    session.info.setdefault(_AFTER_COMMIT, []).append(action)


async def get_db(request: Request) -> AsyncIterator[Session]:
    """One session per request: commit on success, roll back on error, then run after-commit.

    Async, with the blocking work in one hop to the threadpool: making a session does no I/O
    (it connects at its first statement), the commit and the after-commit actions run in
    :func:`_commit` in a worker thread. A rollback (an error answer) runs on the event loop:
    it is short, and awaiting there might be cancelled, leaving the connection checked out.
    """
    async for session in _session(request.app.state.sessionmaker()):
        yield session


async def get_autocommit_db(request: Request) -> AsyncIterator[Session]:
    """:func:`get_db` for requests whose only write is one self-contained statement (an
    external evaluator's claim or result): on PostgreSQL the session runs in autocommit, so
    the statement commits by itself, without ``BEGIN``/``COMMIT`` round trips
    (``service.db.get_sessionmaker``); after-commit actions run once it has. On SQLite it is
    :func:`get_db`."""
    async for session in _session(request.app.state.autocommit_sessionmaker()):
        yield session


async def _session(session: Session) -> AsyncIterator[Session]:
    try:
        yield session
    except BaseException:
        session.info.pop(_AFTER_COMMIT, None)
        try:
            session.rollback()
        finally:
            session.close()
        raise
    await run_in_threadpool(_commit, session)


def _commit(session: Session) -> None:
    try:
        session.commit()
    except BaseException:
        session.info.pop(_AFTER_COMMIT, None)
        session.rollback()
        raise
    finally:
        actions = session.info.pop(_AFTER_COMMIT, [])
        session.close()
    for action in actions:
        try:
            action()
        except Exception:  # the rows are durable: the scheduler's reconcile pass re-sends
            logger.exception("after-commit action %r failed; reconcile will retry it", action)


def get_read_db(request: Request) -> Iterator[Session]:
    """A session for a request that only reads: on SQLite it neither waits for nor blocks
    writers (``BEGIN DEFERRED`` in WAL mode); it is rolled back, never committed."""
    session: Session = request.app.state.read_sessionmaker()
    try:
        yield session
    finally:
        session.rollback()
        session.close()


async def get_settings_dep(request: Request) -> Settings:
    """The settings the app was created with (async: no I/O, so no hop to the threadpool)."""
    return request.app.state.settings


def _key_of(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    return request.headers.get("x-api-key") or None


def _lookup(request: Request, key: str) -> Principal | None:
    with request.app.state.read_sessionmaker() as session:
        return authenticate(session, key)


async def get_principal(request: Request) -> Principal:
    """Who is asking: the principal of the request's API key.

    Raises:
        Unauthorized: no key (``Authorization: Bearer <key>`` or ``X-API-Key``), or an
            unknown or revoked one (401).
    """
    key = _key_of(request)
    if key is None:
        raise Unauthorized(
            "this endpoint needs an API key: send 'Authorization: Bearer <key>' (mfbo keys "
            "create makes one; the embedded default writes one to var/api-key)",
            [("headers.authorization", "missing")],
        )
    principal = await run_in_threadpool(_lookup, request, key)
    if principal is None:
        raise Unauthorized(
            "unknown or revoked API key", [("headers.authorization", "not a valid key")]
        )
    return principal


def _scoped(*scopes: KeyScope, what: str) -> object:
    async def check(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
        if principal.scope not in scopes:
            raise Forbidden(
                f"a {principal.scope} key may not {what}; it needs a "
                + " or ".join(s.value for s in scopes)
                + " key"
            )
        return principal

    return check


# ``scope="function"``: the commit happens before the response is sent, so an answer of 2xx
# always means the rows are stored.
SessionDep = Annotated[Session, Depends(get_db, scope="function")]
AutocommitSessionDep = Annotated[Session, Depends(get_autocommit_db, scope="function")]
ReadSessionDep = Annotated[Session, Depends(get_read_db, scope="function")]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
#: a user's or an admin's key: create, read and steer studies (a user's own only)
UserDep = Annotated[
    Principal, Depends(_scoped(KeyScope.USER, KeyScope.ADMIN, what="read or steer studies"))
]
#: any key: read one study (its spec and status: what a worker needs to compute its work)
ReaderDep = Annotated[
    Principal,
    Depends(_scoped(KeyScope.USER, KeyScope.WORKER, KeyScope.ADMIN, what="read a study")),
]
#: a worker's or an admin's key: claim, heartbeat and report evaluations
WorkerDep = Annotated[
    Principal,
    Depends(_scoped(KeyScope.WORKER, KeyScope.ADMIN, what="claim or report evaluations")),
]
#: an admin's key
AdminDep = Annotated[Principal, Depends(_scoped(KeyScope.ADMIN, what="read service metrics"))]
