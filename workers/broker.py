"""The embedded broker: kombu's SQLAlchemy transport, polling fast enough for a service.

kombu's virtual transports poll an empty queue once a second, which would add up to a second
per hop (API -> worker -> scheduler). The polling interval cannot be passed as a transport
option to this transport (every option goes to ``create_engine``), hence this subclass,
selected by ``workers.celery_app`` for ``sqla+...`` broker URLs.
"""

from __future__ import annotations

from kombu.transport.sqlalchemy import Transport as SQLAlchemyTransport

POLLING_INTERVAL_S = 0.02


class EmbeddedTransport(SQLAlchemyTransport):
    """kombu's SQLAlchemy transport polling every 20 ms."""

    polling_interval = POLLING_INTERVAL_S
