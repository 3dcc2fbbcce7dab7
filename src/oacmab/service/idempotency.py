"""Idempotency-Keys: a write sent again with its key is applied once and answered the same.

For every write answered with a 2xx that carried a key, the key, the hash of its request and
the answer are stored (table ``idempotency``) in the transaction of its event. A group commit
looks up the keys of its requests in one query (:meth:`GroupKeys.load`); a key answered
before, or earlier in the same group, gets that answer again, or :class:`~.base.Conflict` if
it came with another request.
"""

from __future__ import annotations

import json
from typing import Any

from sqlalchemy import Connection, select

from .base import Answer, Conflict
from .models import Idempotency

__all__ = ["GroupKeys"]


class GroupKeys:
    """The keys of one group of writes: those committed before (``stored``: key -> request
    hash, status, response JSON) and those applied in this group."""

    def __init__(self, mission_id: int, stored: dict[str, tuple[str, int, str]]) -> None:
        self.mission_id = mission_id
        self.stored = stored
        self.fresh: dict[str, tuple[str, int, dict[str, Any]]] = {}

    @classmethod
    def load(cls, conn: Connection, mission_id: int, keys: set[str]) -> GroupKeys:
        """The stored records of ``keys`` (one query; none when ``keys`` is empty)."""
        stored: dict[str, tuple[str, int, str]] = {}
        if keys:
            rows = conn.execute(
                select(
                    Idempotency.key,
                    Idempotency.request_hash,
                    Idempotency.status,
                    Idempotency.response,
                ).where(Idempotency.mission_id == mission_id, Idempotency.key.in_(keys))
            ).all()
            stored = {r[0]: (r[1], int(r[2]), r[3]) for r in rows}
        return cls(mission_id, stored)

    def known(self, key: str | None, request_hash: str) -> Answer | Conflict | None:
        """The answer already given under ``key`` (a :class:`Conflict` for another request),
        or None: a new write."""
        if key is None:
            return None
        if key in self.stored:
            h, status, response = self.stored[key]
            return (status, json.loads(response)) if h == request_hash else Conflict(key)
        if key in self.fresh:
            h, status, body = self.fresh[key]
            return (status, body) if h == request_hash else Conflict(key)
        return None

    def add(self, key: str | None, request_hash: str, status: int, body: dict[str, Any]) -> None:
        """Record the answer of a write applied in this group."""
        if key is not None:
            self.fresh[key] = (request_hash, status, body)

    def records(self) -> list[dict[str, Any]]:
        """The rows of the keys applied in this group (inserted with their events)."""
        return [
            {
                "mission_id": self.mission_id,
                "key": key,
                "request_hash": h,
                "status": status,
                "response": json.dumps(body),
            }
            for key, (h, status, body) in self.fresh.items()
        ]
