"""Settings shared by every service, read from the environment (12-factor; the Helm chart sets them)."""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True)
class Settings:
    redis_url: str = "redis://127.0.0.1:6379/0"
    secret: str = ""  # HMAC key for tokens; empty only in open mode
    open_mode: bool = False  # accept clients without a token (local demos)
    placement: str = "packed"  # or "distributed"
    heartbeat_ttl_ms: int = 3000
    heartbeat_interval_s: float = 1.0
    disconnect_grace_s: float = 5.0
    shutdown_grace_s: float = 10.0  # SIGTERM: how long clients get to leave before sessions are released
    drain_grace_s: float = 240.0  # a draining worker serves its sessions at most this long (pod grace: 300 s)
    max_sessions_per_user: int = 2
    allowed_origins: str = ""  # comma-separated; empty: same origin as the gateway only; "*": any
    ice_servers: str = "[]"  # JSON list of {urls, username, credential}; empty: host candidates only
    turn_urls: str = ""  # comma-separated turn: URLs of a TURN server checking TURN REST credentials
    turn_secret: str = ""  # its shared secret: the gateway mints short-lived credentials (gateway/ice.py)
    turn_ttl_s: float = 3600.0
    ice_loopback: bool = False  # tests only: offer 127.0.0.1 as the ICE host candidate
    data_dir: str = (
        "cobalt-data"  # <data_dir>/<task>-<run>.hdf5 (no storage_url); journals: <data_dir>/journal
    )
    storage_url: str = ""  # fsspec URL (s3://bucket/prefix, gs://, file://): one object per episode there
    record: bool = True
    run: str = ""  # collection run name; default: today's UTC date
    gating_file: str = ""  # TOML task-gating policy (docs/curriculum.md); empty: no gating
    study_file: str = ""  # TOML user-study definition (docs/study.md); empty: no study mode
    physics_timestep: float = 0.0  # 0: the task's own (2 ms x 25 substeps for lift)
    pair_code_ttl_s: float = 120.0  # how long a pairing code stays valid (docs/protocol.md, "Pairing")

    @classmethod
    def from_env(cls, env: dict[str, str] | None = None) -> Settings:
        env = dict(os.environ if env is None else env)
        d = cls()
        return cls(
            redis_url=env.get("COBALT_REDIS_URL", d.redis_url),
            secret=env.get("COBALT_SECRET", d.secret),
            open_mode=env.get("COBALT_OPEN", "") in ("1", "true", "yes"),
            placement=env.get("COBALT_PLACEMENT", d.placement),
            heartbeat_ttl_ms=int(env.get("COBALT_HEARTBEAT_TTL_MS", d.heartbeat_ttl_ms)),
            heartbeat_interval_s=float(env.get("COBALT_HEARTBEAT_INTERVAL_S", d.heartbeat_interval_s)),
            disconnect_grace_s=float(env.get("COBALT_DISCONNECT_GRACE_S", d.disconnect_grace_s)),
            ice_servers=env.get("COBALT_ICE_SERVERS", d.ice_servers),
            turn_urls=env.get("COBALT_TURN_URLS", d.turn_urls),
            turn_secret=env.get("COBALT_TURN_SECRET", d.turn_secret),
            turn_ttl_s=float(env.get("COBALT_TURN_TTL_S", d.turn_ttl_s)),
            ice_loopback=env.get("COBALT_ICE_LOOPBACK", "") in ("1", "true", "yes"),
            shutdown_grace_s=float(env.get("COBALT_SHUTDOWN_GRACE_S", d.shutdown_grace_s)),
            drain_grace_s=float(env.get("COBALT_DRAIN_GRACE_S", d.drain_grace_s)),
            max_sessions_per_user=int(env.get("COBALT_MAX_SESSIONS_PER_USER", d.max_sessions_per_user)),
            allowed_origins=env.get("COBALT_ALLOWED_ORIGINS", d.allowed_origins),
            data_dir=env.get("COBALT_DATA_DIR", d.data_dir),
            storage_url=env.get("COBALT_STORAGE_URL", d.storage_url),
            record=env.get("COBALT_RECORD", "1") not in ("0", "false", "no"),
            run=env.get("COBALT_RUN", d.run),
            physics_timestep=float(env.get("COBALT_PHYSICS_TIMESTEP", d.physics_timestep)),
            gating_file=env.get("COBALT_GATING_FILE", d.gating_file),
            study_file=env.get("COBALT_STUDY_FILE", d.study_file),
            pair_code_ttl_s=float(env.get("COBALT_PAIR_CODE_TTL_S", d.pair_code_ttl_s)),
        )
