"""ICE servers and TURN REST credentials (gateway/ice.py): what /ice.json gives a browser."""

from __future__ import annotations

import base64
import hashlib
import hmac

import pytest

from gateway.ice import TurnConfig, minted, parse_turn, servers, static_servers

TURN = TurnConfig(("turn:t.example:3478?transport=udp", "turn:t.example:3478?transport=tcp"), "s3cret", 600)


def test_no_turn_configured_is_none() -> None:
    assert parse_turn("", "") is None
    assert servers([{"urls": "stun:s.example"}], None, "browser", 0.0) == [{"urls": "stun:s.example"}]


def test_turn_settings_parse_and_half_a_configuration_is_refused() -> None:
    got = parse_turn(" turn:a:3478?transport=udp , turns:a:5349 ", "k", 60)
    assert got == TurnConfig(("turn:a:3478?transport=udp", "turns:a:5349"), "k", 60)
    for urls, secret in (("turn:a:3478", ""), ("", "k")):
        with pytest.raises(ValueError, match="go together"):
            parse_turn(urls, secret)
    with pytest.raises(ValueError, match="turn: or turns:"):
        parse_turn("stun:a:3478", "k")
    with pytest.raises(ValueError, match="positive"):
        parse_turn("turn:a", "k", 0)


def test_minted_credentials_expire_after_the_ttl_and_verify_with_the_secret() -> None:
    entry = minted(TURN, "browser", now=1_700_000_000.4)
    assert entry["urls"] == list(TURN.urls)
    expiry, label = entry["username"].split(":")
    assert (int(expiry), label) == (1_700_000_600, "browser")
    # what coturn's --use-auth-secret computes from the username alone
    expect = base64.b64encode(hmac.new(b"s3cret", entry["username"].encode(), hashlib.sha1).digest()).decode()
    assert entry["credential"] == expect
    other = minted(TurnConfig(TURN.urls, "another", 600), "browser", now=1_700_000_000.4)
    assert other["credential"] != entry["credential"]  # a guessed secret gives other passwords


def test_static_servers_come_first_then_turn() -> None:
    static = static_servers('[{"urls": "stun:s.example:3478"}]')
    got = servers(static, TURN, "browser", 0.0)
    assert got[0] == {"urls": "stun:s.example:3478"} and got[1]["urls"] == list(TURN.urls)


def test_static_servers_refuse_bad_shapes() -> None:
    with pytest.raises(ValueError, match="JSON list"):
        static_servers('{"urls": "stun:x"}')
    with pytest.raises(ValueError, match="needs 'urls'"):
        static_servers('[{"url": "stun:x"}]')
