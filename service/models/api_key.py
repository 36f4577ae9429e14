"""The ``api_keys`` table: who may call the API, as what, on whose behalf.

Only a SHA-256 digest of each key is stored (keys are 256-bit random tokens, so a fast hash
is enough; a stolen table gives no usable key), with its first characters to tell keys
apart in listings.
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import Integer, String
from sqlalchemy.orm import Mapped, mapped_column

from service.models.base import Base, UTCDateTime, utcnow
from service.models.enums import KeyScope
from service.models.study import enum_column


class ApiKey(Base):
    """One API key: its scope, its owner (the user whose studies it sees), its digest."""

    __tablename__ = "api_keys"
    __table_args__ = {"sqlite_autoincrement": True}  # ids never given twice (0004)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    owner: Mapped[str] = mapped_column(String(200), index=True)
    scope: Mapped[KeyScope] = mapped_column(enum_column(KeyScope, "key_scope"))
    digest: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)
