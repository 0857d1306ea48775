"""Tokens: signed, expiring, naming the user and the allowed tasks."""

from __future__ import annotations

import pytest

from gateway.auth import TokenVerifier, create_token
from protocol.messages import ErrorCode, ProtocolError

SECRET = "unit-test-secret-0123456789abcdef"
OTHER_KEY = "other-key-0123456789abcdef0123456789"
NOW = 1_800_000_000.0


def refused(verifier: TokenVerifier, token: str | None, now: float = NOW) -> str:
    with pytest.raises(ProtocolError) as info:
        verifier.verify(token, now)
    return info.value.code


def test_valid_token_names_user_and_tasks() -> None:
    ident = TokenVerifier(SECRET).verify(create_token(SECRET, "ada", ["lift"], 60, NOW), NOW + 1)
    assert ident.user == "ada" and ident.may_drive("lift") and not ident.may_drive("stack")
    every = TokenVerifier(SECRET).verify(create_token(SECRET, "bo", None, 60, NOW), NOW)
    assert every.tasks is None and every.may_drive("anything")


def test_expired_forged_missing_tokens_are_refused() -> None:
    v = TokenVerifier(SECRET)
    token = create_token(SECRET, "ada", ["lift"], 60, NOW)
    assert refused(v, token, NOW + 61) == ErrorCode.AUTH_EXPIRED
    assert refused(v, create_token(OTHER_KEY, "ada", None, 60, NOW)) == ErrorCode.AUTH_INVALID
    assert refused(v, token[:-4] + "AAAA") == ErrorCode.AUTH_INVALID
    assert refused(v, "not.a.jwt") == ErrorCode.AUTH_INVALID
    assert refused(v, None) == ErrorCode.NOT_AUTHENTICATED


def test_open_mode_admits_guests_but_still_checks_presented_tokens() -> None:
    v = TokenVerifier(SECRET, open_mode=True)
    assert v.verify(None, NOW).user.startswith("guest-")
    assert refused(v, create_token(OTHER_KEY, "x", None, 60, NOW)) == ErrorCode.AUTH_INVALID


def test_a_secured_gateway_needs_a_secret() -> None:
    with pytest.raises(ValueError, match="COBALT_SECRET"):
        TokenVerifier("")
