"""Signed, expiring tokens that name a user and the tasks they may drive.

Tokens are HS256 JWTs (PyJWT). Verification is pure: the caller passes the current time, so expiry
is tested without sleeping. In open mode a client without a token becomes an anonymous user.

Least privilege: a token drives exactly the tasks its `tasks` claim lists; a missing or empty claim
drives none, and every task needs an explicit `"*"`. `iat` is required, because revoking a user
refuses the tokens issued until then (docs/protocol.md, Tokens).
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence
from dataclasses import dataclass, field

import jwt

from protocol.messages import ErrorCode, ProtocolError

ALGORITHM = "HS256"
AUDIENCE = "cobalt"


@dataclass(frozen=True)
class Identity:
    user: str
    tasks: frozenset[str] | None  # None: every task (the explicit "*"); empty: none
    token_id: str = ""
    expires: float | None = None
    issued_at: float = 0.0

    def may_drive(self, task: str) -> bool:
        return self.tasks is None or task in self.tasks


def create_token(secret: str, user: str, tasks: Sequence[str], ttl_s: float, now: float) -> str:
    """A token for `user` that drives `tasks` (`["*"]`: every task) for `ttl_s` seconds from `now`."""
    if not secret:
        raise ValueError("a token secret is required (set COBALT_SECRET)")
    tasks = [t for t in tasks if t]
    if not tasks:
        raise ValueError("a token must name the tasks it may drive (or '*' for every task)")
    claims = {
        "sub": user,
        "aud": AUDIENCE,
        "iat": int(now),
        "exp": int(now + ttl_s),
        "jti": secrets.token_hex(8),
        "tasks": tasks,
    }
    return jwt.encode(claims, secret, algorithm=ALGORITHM)


@dataclass
class Revocations:
    """Revoked token ids and users (revoked at a time: older tokens of theirs are refused).

    The gateway refreshes it from Redis every few seconds; verification stays pure."""

    token_ids: frozenset[str] = frozenset()
    users: dict[str, float] = field(default_factory=dict)

    def revoked(self, identity: Identity, issued_at: float) -> bool:
        cutoff = self.users.get(identity.user)
        return identity.token_id in self.token_ids or (cutoff is not None and issued_at <= cutoff)


class TokenVerifier:
    def __init__(self, secret: str, open_mode: bool = False) -> None:
        if not secret and not open_mode:
            raise ValueError("COBALT_SECRET must be set unless the gateway runs in open mode")
        self.secret = secret
        self.open_mode = open_mode
        self.revocations = Revocations()

    def verify(self, token: str | None, now: float) -> Identity:
        if not token:
            if self.open_mode:  # unique across gateways: the per-user session limit counts by name
                return Identity(user=f"guest-{secrets.token_hex(4)}", tasks=None)
            raise ProtocolError(ErrorCode.NOT_AUTHENTICATED, "this gateway requires a token in 'hello'")
        if not self.secret:
            raise ProtocolError(ErrorCode.AUTH_INVALID, "this open-mode gateway has no key to check tokens")
        try:
            claims = jwt.decode(
                token,
                self.secret,
                algorithms=[ALGORITHM],
                audience=AUDIENCE,
                options={
                    "verify_exp": False,
                    "verify_iat": False,
                    "verify_nbf": False,
                    "require": ["sub", "exp", "aud", "iat"],
                },
            )
        except jwt.InvalidTokenError as exc:
            raise ProtocolError(ErrorCode.AUTH_INVALID, f"token rejected: {exc}") from None
        if float(claims["exp"]) <= now:
            raise ProtocolError(ErrorCode.AUTH_EXPIRED, "token expired; ask for a new one")
        tasks = claims.get("tasks", [])
        if not isinstance(tasks, list) or not all(isinstance(t, str) for t in tasks):
            raise ProtocolError(
                ErrorCode.AUTH_INVALID, "token rejected: 'tasks' must be a list of task names"
            )
        allowed = None if "*" in tasks else frozenset(t for t in tasks if t)
        ident = Identity(
            str(claims["sub"]),
            allowed,
            str(claims.get("jti", "")),
            float(claims["exp"]),
            float(claims["iat"]),
        )
        if self.revocations.revoked(ident, ident.issued_at):
            raise ProtocolError(ErrorCode.AUTH_REVOKED, "this token was revoked")
        return ident
