"""A thin Kubernetes client: the few calls the operator makes, as plain dicts.

Each method is one API verb on one resource, and rbac.RULES lists exactly these; keep the two in
step (tests/chart checks the chart's Role against rbac.RULES, tests/operator checks real traffic).
"""

from __future__ import annotations

import json
import os
from collections.abc import Awaitable
from typing import Any

from kubernetes_asyncio import client, config
from kubernetes_asyncio.client.exceptions import ApiException

USER_AGENT = "cobalt-operator"


async def connect() -> client.ApiClient:
    """In-cluster service account when there is one, else $KUBECONFIG (read now, not at import)."""
    if os.environ.get("KUBERNETES_SERVICE_HOST"):
        config.load_incluster_config()
        api = client.ApiClient()
    else:
        cfg = client.Configuration()
        await config.load_kube_config(config_file=os.environ.get("KUBECONFIG"), client_configuration=cfg)
        api = client.ApiClient(configuration=cfg)
    api.user_agent = USER_AGENT
    return api


async def _json(resp: Any) -> Any:
    return json.loads(await resp.read())


async def _raw(call: Awaitable[Any]) -> Any:
    """Raw dicts (no model round-trip); unpreloaded responses don't raise, so check the status here."""
    resp = await call
    if resp.status >= 400:
        raise ApiException(status=resp.status, reason=(await resp.read()).decode(errors="replace")[:500])
    return resp


class Kube:
    def __init__(self, api: client.ApiClient) -> None:
        self.apps = client.AppsV1Api(api)
        self.core = client.CoreV1Api(api)

    async def get_deployment(self, namespace: str, name: str) -> dict[str, Any] | None:
        try:
            resp = await _raw(self.apps.read_namespaced_deployment(name, namespace, _preload_content=False))
        except ApiException as exc:
            if exc.status == 404:
                return None
            raise
        return await _json(resp)

    async def create_deployment(self, namespace: str, body: dict[str, Any]) -> dict[str, Any] | None:
        """Create, or None when it already exists (someone else, or an earlier try, made it)."""
        try:
            resp = await _raw(self.apps.create_namespaced_deployment(namespace, body, _preload_content=False))
        except ApiException as exc:
            if exc.status == 409:
                return None
            raise
        return await _json(resp)

    async def patch_deployment(self, namespace: str, name: str, body: dict[str, Any]) -> None:
        await _raw(self.apps.patch_namespaced_deployment(
            name, namespace, body, _content_type="application/merge-patch+json", _preload_content=False))

    async def delete_deployment(self, namespace: str, name: str) -> bool:
        try:
            await _raw(self.apps.delete_namespaced_deployment(
                name, namespace, propagation_policy="Background", _preload_content=False))
        except ApiException as exc:
            if exc.status == 404:
                return False
            raise
        return True

    async def list_pods(self, namespace: str, labels: dict[str, str]) -> list[dict[str, Any]]:
        selector = ",".join(f"{k}={v}" for k, v in labels.items())
        resp = await _raw(
            self.core.list_namespaced_pod(namespace, label_selector=selector, _preload_content=False))
        items: list[dict[str, Any]] = (await _json(resp)).get("items") or []
        # Filter here too: it costs nothing and keeps us right where a server ignores the selector.
        return [p for p in items
                if all(p.get("metadata", {}).get("labels", {}).get(k) == v for k, v in labels.items())]

    async def patch_pod(self, namespace: str, name: str, body: dict[str, Any]) -> None:
        """Patch a pod; one that went away since it was listed is no error (the next tick relists)."""
        try:
            await _raw(self.core.patch_namespaced_pod(
                name, namespace, body, _content_type="application/merge-patch+json", _preload_content=False))
        except ApiException as exc:
            if exc.status != 404:
                raise

    async def delete_pod(self, namespace: str, name: str) -> bool:
        try:
            await _raw(self.core.delete_namespaced_pod(name, namespace, _preload_content=False))
        except ApiException as exc:
            if exc.status == 404:
                return False
            raise
        return True
