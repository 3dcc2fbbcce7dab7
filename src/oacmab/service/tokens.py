"""Access tokens: creation, hashing, authentication, and the cache of known tokens.

A token is 256 random bits (``secrets.token_urlsafe(32)``); the database stores only its
SHA-256 (no KDF is needed for random tokens). Tokens are never revoked or changed, so a hash
once found is kept in memory: authenticating a known token costs one SHA-256.
"""

from __future__ import annotations

import hashlib
import secrets
import time

from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from ..errors import UserError
from .base import ROLES, MissionInfo, Principal
from .models import Mission, Token

__all__ = ["Tokens", "hash_token"]


def hash_token(token: str) -> str:
    """The stored form of a token: its SHA-256, hex."""
    return hashlib.sha256(token.encode()).hexdigest()


def _check_role_and_user(role: str, user: str) -> None:
    """A :class:`UserError` naming the option unless ``role`` is one of :data:`ROLES` and
    ``user`` a name of 1 to 64 characters."""
    if role not in ROLES:
        raise UserError(f"--role must be one of {', '.join(ROLES)}, got {role!r}")
    if not user or len(user) > 64:
        raise UserError("--user must be a name of 1 to 64 characters")


class Tokens:
    """The tokens of one database: ``engine`` reads, ``write_engine`` writes."""

    def __init__(self, engine: Engine, write_engine: Engine) -> None:
        self.engine, self.write_engine = engine, write_engine
        self._known: dict[str, Principal] = {}  # hash -> holder (set atomically)

    def create(self, info: MissionInfo, role: str, user: str) -> str:
        """A new token for ``user`` with ``role`` on mission ``info``; a scientist of a
        mission that declares its reporters must be one of them."""
        _check_role_and_user(role, user)
        reporters = info.spec.reporters
        if role == "scientist" and reporters and user not in reporters:
            names = ", ".join(sorted(reporters))
            raise UserError(
                f"--user {user!r}: mission {info.name!r} declares the reporters {names}"
            )
        token = secrets.token_urlsafe(32)
        with Session(self.write_engine) as s, s.begin():
            s.add(
                Token(
                    mission_id=info.id,
                    token_hash=hash_token(token),
                    role=role,
                    user=user,
                    created=time.time(),
                )
            )
        return token

    def authenticate(self, token: str) -> Principal | None:
        """The token's holder: from the cache, else one indexed lookup of its hash."""
        h = hash_token(token)
        p = self._known.get(h)
        if p is None:
            p = self._lookup(h)
            if p is not None:
                self._known[h] = p
        return p

    def _lookup(self, token_hash: str) -> Principal | None:
        with Session(self.engine) as s:
            row = s.execute(
                select(Token, Mission.name)
                .join(Mission, Mission.id == Token.mission_id)
                .where(Token.token_hash == token_hash)
            ).one_or_none()
            if row is None:
                return None
            t, name = row
            return Principal(int(t.id), int(t.mission_id), name, t.role, t.user)
