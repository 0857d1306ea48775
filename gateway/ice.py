"""ICE servers for a browser and for the gateway's own media peer: the static COBALT_ICE_SERVERS plus,
with a TURN server configured (COBALT_TURN_URLS + COBALT_TURN_SECRET), credentials minted per request.

Minted credentials follow the TURN REST scheme coturn checks with `--use-auth-secret`: the username
is `<expiry unix time>:<label>` and the password base64(HMAC-SHA1(secret, username)). A browser gets
credentials that stop working after `ttl_s`, so a leaked /ice.json is no lasting open relay, and
nothing is stored: coturn recomputes the HMAC. Pure: the clock is an argument.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class TurnConfig:
    urls: tuple[str, ...]
    secret: str
    ttl_s: float = 3600.0


def parse_turn(urls: str, secret: str, ttl_s: float = 3600.0) -> TurnConfig | None:
    """The TURN settings, or None when no TURN server is configured. Half a configuration is an error."""
    listed = tuple(u.strip() for u in urls.split(",") if u.strip())
    if not listed and not secret:
        return None
    if not listed or not secret:
        raise ValueError("COBALT_TURN_URLS and COBALT_TURN_SECRET go together (TURN REST credentials)")
    bad = [u for u in listed if not u.startswith(("turn:", "turns:"))]
    if bad:
        raise ValueError(f"COBALT_TURN_URLS must be turn: or turns: URLs, got {bad}")
    if ttl_s <= 0:
        raise ValueError(f"COBALT_TURN_TTL_S must be positive, got {ttl_s}")
    return TurnConfig(listed, secret, ttl_s)


def credential(secret: str, username: str) -> str:
    digest = hmac.new(secret.encode(), username.encode(), hashlib.sha1).digest()
    return base64.b64encode(digest).decode()


def minted(turn: TurnConfig, label: str, now: float) -> dict[str, Any]:
    """One RTCIceServer entry for `turn`, valid until now + ttl."""
    username = f"{int(now + turn.ttl_s)}:{label}"
    return {"urls": list(turn.urls), "username": username, "credential": credential(turn.secret, username)}


def static_servers(raw: str) -> list[dict[str, Any]]:
    """COBALT_ICE_SERVERS: a JSON list of {urls, username?, credential?}; typed error otherwise."""
    items = json.loads(raw or "[]")
    if not isinstance(items, list):
        raise ValueError("COBALT_ICE_SERVERS must be a JSON list of {urls, username, credential}")
    for item in items:
        if not isinstance(item, dict) or "urls" not in item:
            raise ValueError(f"an ICE server needs 'urls': {item!r}")
    return items


def servers(
    static: list[dict[str, Any]], turn: TurnConfig | None, label: str, now: float
) -> list[dict[str, Any]]:
    """What /ice.json returns and what the media peer uses: the static servers, then minted TURN."""
    return [*static, minted(turn, label, now)] if turn is not None else list(static)
