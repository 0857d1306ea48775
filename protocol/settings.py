"""Settings shared by every service, read from the environment (12-factor; the Helm chart sets them)."""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True)
class Settings:
    redis_url: str = "redis://127.0.0.1:6379/0"
    secret: str = ""  # HMAC key for tokens; empty only in open mode
    open_mode: bool = False  # accept clients without a token (local demos)
    region: str = "local"
    placement: str = "packed"  # or "distributed"
    heartbeat_ttl_ms: int = 3000
    heartbeat_interval_s: float = 1.0
    disconnect_grace_s: float = 5.0

    @classmethod
    def from_env(cls, env: dict[str, str] | None = None) -> Settings:
        env = dict(os.environ if env is None else env)
        d = cls()
        return cls(
            redis_url=env.get("COBALT_REDIS_URL", d.redis_url),
            secret=env.get("COBALT_SECRET", d.secret),
            open_mode=env.get("COBALT_OPEN", "") in ("1", "true", "yes"),
            region=env.get("COBALT_REGION", d.region),
            placement=env.get("COBALT_PLACEMENT", d.placement),
            heartbeat_ttl_ms=int(env.get("COBALT_HEARTBEAT_TTL_MS", d.heartbeat_ttl_ms)),
            heartbeat_interval_s=float(env.get("COBALT_HEARTBEAT_INTERVAL_S", d.heartbeat_interval_s)),
            disconnect_grace_s=float(env.get("COBALT_DISCONNECT_GRACE_S", d.disconnect_grace_s)),
        )
