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
    every = TokenVerifier(SECRET).verify(create_token(SECRET, "bo", ["*"], 60, NOW), NOW)
    assert every.tasks is None and every.may_drive("anything")


def test_expired_forged_missing_tokens_are_refused() -> None:
    v = TokenVerifier(SECRET)
    token = create_token(SECRET, "ada", ["lift"], 60, NOW)
    assert refused(v, token, NOW + 61) == ErrorCode.AUTH_EXPIRED
    assert refused(v, create_token(OTHER_KEY, "ada", ["*"], 60, NOW)) == ErrorCode.AUTH_INVALID
    assert refused(v, token[:-4] + "AAAA") == ErrorCode.AUTH_INVALID
    assert refused(v, "not.a.jwt") == ErrorCode.AUTH_INVALID
    assert refused(v, None) == ErrorCode.NOT_AUTHENTICATED


def test_open_mode_admits_guests_but_still_checks_presented_tokens() -> None:
    v = TokenVerifier(SECRET, open_mode=True)
    assert v.verify(None, NOW).user.startswith("guest-")
    assert refused(v, create_token(OTHER_KEY, "x", ["*"], 60, NOW)) == ErrorCode.AUTH_INVALID


def test_a_secured_gateway_needs_a_secret() -> None:
    with pytest.raises(ValueError, match="COBALT_SECRET"):
        TokenVerifier("")


def unsigned_claims_token(secret: str, **claims: object) -> str:
    """A correctly signed token with exactly these claims (what a third-party issuer might mint)."""
    import jwt

    base: dict[str, object] = {"sub": "mallory", "aud": "cobalt", "exp": int(NOW + 60), "iat": int(NOW)}
    base.update(claims)
    return jwt.encode({k: v for k, v in base.items() if v is not None}, secret, algorithm="HS256")


@pytest.mark.parametrize("tasks", [None, [], [""]])
def test_a_token_without_tasks_drives_no_task(tasks: object) -> None:
    """Least privilege: a missing or empty `tasks` claim is no permission, never every task."""
    ident = TokenVerifier(SECRET).verify(unsigned_claims_token(SECRET, tasks=tasks), NOW)
    assert ident.tasks == frozenset()
    assert not ident.may_drive("lift") and not ident.may_drive("anything")


def test_every_task_needs_an_explicit_star() -> None:
    ident = TokenVerifier(SECRET).verify(unsigned_claims_token(SECRET, tasks=["*"]), NOW)
    assert ident.may_drive("lift") and ident.may_drive("stack")


@pytest.mark.parametrize("tasks", ["*", "lift", [1, 2], {"a": 1}])
def test_a_malformed_tasks_claim_is_refused(tasks: object) -> None:
    assert (
        refused(TokenVerifier(SECRET), unsigned_claims_token(SECRET, tasks=tasks)) == ErrorCode.AUTH_INVALID
    )


def test_iat_is_a_required_claim() -> None:
    """Revoking a user compares against `iat`, so a token without it cannot be checked: refused."""
    token = unsigned_claims_token(SECRET, tasks=["lift"], iat=None)
    with pytest.raises(ProtocolError) as info:
        TokenVerifier(SECRET).verify(token, NOW)
    assert info.value.code == ErrorCode.AUTH_INVALID and "iat" in info.value.reason


def test_create_token_refuses_to_mint_without_tasks() -> None:
    for tasks in ([], [""]):
        with pytest.raises(ValueError, match="tasks"):
            create_token(SECRET, "ada", tasks, 60, NOW)


def test_revoking_a_user_refuses_tokens_issued_until_then_only() -> None:
    v = TokenVerifier(SECRET)
    old = create_token(SECRET, "ada", ["lift"], 600, NOW)
    v.revocations.users["ada"] = NOW + 1
    assert refused(v, old, NOW + 2) == ErrorCode.AUTH_REVOKED
    assert v.verify(create_token(SECRET, "ada", ["lift"], 600, NOW + 5), NOW + 6).user == "ada"
