"""Where a running `cobalt up` says how to reach it, so other commands find it by themselves.

`cobalt up` writes one small JSON file per running platform (its pid, Redis URL, web URL, data dir
and, for `--secure`, the signing key it made up) into a well-known folder, and a copy into its data
dir; it removes both when it stops. `cobalt token revoke`, `cobalt token create` and any other
command that needs the platform's Redis or key read them instead of guessing 127.0.0.1:6379:

- the folder is `$COBALT_STATE_DIR`, else `$XDG_RUNTIME_DIR/cobalt`, else `~/.local/state/cobalt`;
- files of processes that are gone (a `cobalt up` killed with SIGKILL) are ignored;
- the files are created mode 0600: they may hold the local platform's signing key.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

FILE_NAME = "cobalt-up.json"


class NoPlatform(Exception):
    """No Redis was named and no running `cobalt up` was found (or several were): say how to fix it."""


@dataclass(frozen=True)
class UpState:
    pid: int
    redis_url: str
    http_url: str
    data_dir: str
    secure: bool = False
    secret: str = ""  # only for a `--secure` platform whose key `cobalt up` generated


def state_dir(env: dict[str, str] | None = None) -> Path:
    env = dict(os.environ if env is None else env)
    if env.get("COBALT_STATE_DIR"):
        return Path(env["COBALT_STATE_DIR"])
    if env.get("XDG_RUNTIME_DIR"):
        return Path(env["XDG_RUNTIME_DIR"]) / "cobalt"
    return Path.home() / ".local" / "state" / "cobalt"


def _write(path: Path, state: UpState) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump(asdict(state), f)
    os.replace(tmp, path)


def publish(state: UpState) -> list[Path]:
    """Write the state file (the well-known one, named by pid, and the data dir's); returns both."""
    paths = [state_dir() / f"up-{state.pid}.json", Path(state.data_dir) / FILE_NAME]
    for path in paths:
        _write(path, state)
    return paths


def withdraw(paths: list[Path]) -> None:
    for path in paths:
        path.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _read(path: Path) -> UpState | None:
    try:
        raw = json.loads(path.read_text())
        state = UpState(**raw)
    except (OSError, ValueError, TypeError):
        return None
    return state if _alive(state.pid) else None


def running() -> list[UpState]:
    """Every live `cobalt up` of this user (the well-known folder, then ./cobalt-data), by pid."""
    found: dict[int, UpState] = {}
    candidates = sorted(state_dir().glob("up-*.json"))
    data_dir = Path(os.environ.get("COBALT_DATA_DIR", "cobalt-data"))
    candidates.append(data_dir / FILE_NAME)
    for path in candidates:
        state = _read(path)
        if state is not None:
            found.setdefault(state.pid, state)
    return list(found.values())


def the_running() -> UpState:
    """The one running `cobalt up`, or NoPlatform saying why there is not exactly one."""
    ups = running()
    if not ups:
        raise NoPlatform(
            f"no running `cobalt up` found (looked in {state_dir()}); start one, or name a Redis "
            "with --redis URL or COBALT_REDIS_URL"
        )
    if len(ups) > 1:
        urls = ", ".join(f"{u.redis_url} (pid {u.pid})" for u in ups)
        raise NoPlatform(f"several `cobalt up` are running ({urls}); pick one with --redis URL")
    return ups[0]


def redis_url(explicit: str | None = None) -> str:
    """--redis, else $COBALT_REDIS_URL, else the running `cobalt up`'s Redis."""
    return explicit or os.environ.get("COBALT_REDIS_URL") or the_running().redis_url
