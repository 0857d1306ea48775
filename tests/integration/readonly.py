"""Run a process the way a pod's security context runs it: root filesystem read-only except the
directories given (the pod's emptyDirs and volumes), no capabilities, no privilege escalation.

A private mount namespace (`unshare --mount`, needs root) remounts `/` read-only, then bind-mounts
each writable directory onto itself read-write; only that namespace sees it. `setpriv` then empties the
capability bounding set and sets no_new_privs before exec, as `capabilities: {drop: [ALL]}` and
`allowPrivilegeEscalation: false` do. What it cannot stand in for: `runAsNonRoot` (the process keeps
uid 0, without capabilities: this machine's Python lives under a root-only home), so the check that
no file needs root's identity stays with the image (docker/*.Dockerfile: USER 10001).
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
from collections.abc import Sequence


def available() -> str | None:
    """None if such a sandbox can be made here, else why not."""
    if os.geteuid() != 0:
        return "a private read-only mount namespace needs root"
    for tool in ("unshare", "setpriv", "mount"):
        if shutil.which(tool) is None:
            return f"{tool} (util-linux) is not installed"
    probe = subprocess.run(wrap(["true"], []), capture_output=True, text=True)
    if probe.returncode != 0:
        return f"unshare --mount failed: {probe.stderr.strip()}"
    return None


def wrap(argv: Sequence[str], writable: Sequence[str]) -> list[str]:
    """`argv` under a read-only root with only `writable` (existing directories) writable. The process
    keeps the caller's pid (every step execs), so signals sent to it reach `argv` itself."""
    binds = "".join(
        f"mount --bind {q} {q} && mount -o remount,bind,rw {q} && " for q in map(shlex.quote, writable)
    )
    script = (
        f"mount --make-rprivate / && mount --bind / / && mount -o remount,bind,ro / && {binds}"
        'exec setpriv --no-new-privs --bounding-set=-all --inh-caps=-all -- "$@"'
    )
    return ["unshare", "--mount", "--", "sh", "-c", script, "sandbox", *argv]
