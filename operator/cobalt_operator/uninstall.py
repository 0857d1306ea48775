"""`helm uninstall`'s pre-delete hook: delete the release's TeleopPools and wait until they are gone.

Helm deletes a release's resources in its own order: the operator's Role goes before the custom
resources, so an operator left without rights could never release its finalizer, the pools would
stay Terminating and their (GPU) worker Deployments would keep running. Run first, while the
operator still works, this lets it drain each pool's deletion normally; owner references then let
the garbage collector remove the Deployments and their pods.

    python -m cobalt_operator.uninstall --namespace NS --release NAME [--timeout 300]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time
from typing import Any

from kubernetes_asyncio import client
from kubernetes_asyncio.client.exceptions import ApiException

from cobalt_operator.kube import _json, _raw, connect
from cobalt_operator.rbac import GROUP, PLURAL, VERSION

RELEASE_LABEL = "app.kubernetes.io/instance"
USER_AGENT = "cobalt-uninstall"  # not the operator's: its traffic is checked against rbac.RULES


async def _names(api: client.CustomObjectsApi, namespace: str, release: str) -> list[str]:
    resp = await _raw(
        api.list_namespaced_custom_object(
            GROUP,
            VERSION,
            namespace,
            PLURAL,
            label_selector=f"{RELEASE_LABEL}={release}",
            _preload_content=False,
        )
    )
    items: list[dict[str, Any]] = (await _json(resp)).get("items") or []
    return sorted(
        p["metadata"]["name"]
        for p in items
        if (p["metadata"].get("labels") or {}).get(RELEASE_LABEL) == release
    )


async def uninstall(namespace: str, release: str, timeout_s: float) -> int:
    """Delete every pool of `release`; returns how many, once none is left (TimeoutError if not)."""
    api_client = await connect()
    api_client.user_agent = USER_AGENT
    try:
        api = client.CustomObjectsApi(api_client)
        names = await _names(api, namespace, release)
        for name in names:
            try:
                await _raw(
                    api.delete_namespaced_custom_object(
                        GROUP, VERSION, namespace, PLURAL, name, _preload_content=False
                    )
                )
            except ApiException as exc:
                if exc.status != 404:
                    raise
        deadline = time.monotonic() + timeout_s
        while left := set(names) & set(await _names(api, namespace, release)):
            if time.monotonic() > deadline:
                raise TimeoutError(f"pools still there after {timeout_s:.0f} s: {', '.join(sorted(left))}")
            await asyncio.sleep(0.5)
        return len(names)
    finally:
        await api_client.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m cobalt_operator.uninstall", description=__doc__.split("\n")[0]
    )
    p.add_argument("--namespace", default=os.environ.get("POD_NAMESPACE", "default"))
    p.add_argument("--release", default=os.environ.get("COBALT_RELEASE", ""))
    p.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for the pools to go")
    args = p.parse_args(argv)
    if not args.release:
        p.error("--release (or COBALT_RELEASE) is required")
    try:
        n = asyncio.run(uninstall(args.namespace, args.release, args.timeout))
    except TimeoutError as exc:
        print(f"uninstall: {exc}", file=sys.stderr)
        return 1
    print(f"deleted {n} pool(s) of release {args.release} in {args.namespace}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
