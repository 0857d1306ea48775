"""kmock 0.8's KubernetesEmulator, fixed where kopf, kubernetes_asyncio and kubectl need it, in a thread.

The fixes (each one a measured failure first; see /work/shared/notes/kubernetes-testing.md):
1. resourceVersion/uid/creationTimestamp on create, a new resourceVersion on every patch (kopf's
   JSON-patch `test` op needs them); 2. a failed JSON-patch `test` is a 422 conflict, not a 500;
3. a POST to a namespaced URL stores metadata.namespace; 4. `generateName` gets a name (kopf's
   events); 5. `/api/v1` discovery says groupVersion "v1"; 6. lists carry kind/apiVersion and
   errors the canonical reasons (NotFound, AlreadyExists); 7. `watch=True` (any case) is a watch.

The emulator runs in its own thread and loop, so tests are plain sync functions and nothing ever
blocks the loop that serves the API. It has no controllers, no GC, no admission, no RBAC, and
ignores label selectors: tests create the Pods themselves.
"""

from __future__ import annotations

import asyncio
import datetime
import json
import threading
import urllib.error
import urllib.request
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import attrs
import jsonpatch
import kmock
import yaml
from kmock._internal import enums, rendering

USER_AGENT = "cobalt-tests"


@attrs.define(kw_only=True)
class Emulator(kmock.KubernetesEmulator):
    _rv: int = attrs.field(default=0, init=False)

    async def _handle(self, request: rendering.Request) -> Any:
        watch = str(request.params.get("watch", "")).lower() in ("true", "1")
        if request.action == enums.action.LIST and watch:
            fixed = attrs.evolve(request, action=enums.action.WATCH)
            self._requests[:] = [fixed if r is request else r for r in self._requests]
            request = fixed
        if request.resource is not None and request.action in (enums.action.CREATE, enums.action.UPDATE):
            self._rv += 1
            rv = str(self._rv)
            if request.action == enums.action.CREATE and isinstance(request.data, dict):
                meta = request.data.setdefault("metadata", {})
                if not meta.get("name") and meta.get("generateName"):
                    meta["name"] = meta["generateName"] + uuid.uuid4().hex[:5]
                meta.update(resourceVersion=rv, uid=str(uuid.uuid4()), generation=1,
                            creationTimestamp=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
                if request.namespace:
                    meta.setdefault("namespace", request.namespace)
            elif isinstance(request.data, dict):
                request.data.setdefault("metadata", {})["resourceVersion"] = rv
            elif isinstance(request.data, list):
                request.data.append({"op": "add", "path": "/metadata/resourceVersion", "value": rv})
        return await super()._handle(request)

    async def _serve_version(self, request: rendering.Request) -> Any:
        out = await super()._serve_version(request)
        out["groupVersion"] = out["groupVersion"].lstrip("/")
        return out

    async def _serve_list(self, request: rendering.Request) -> Any:
        out = await super()._serve_list(request)
        res = request.resource
        info = self.resources[res] if res is not None else None
        kind = info.kind if info is not None and info.kind else "Object"
        out["kind"] = f"{kind}List"
        out["apiVersion"] = f"{res.group}/{res.version}".lstrip("/") if res is not None else "v1"
        out["metadata"] = {"resourceVersion": str(self._rv)}
        return out

    async def _render_error(self, exc: Exception) -> Any:
        if isinstance(exc, jsonpatch.JsonPatchTestFailed | jsonpatch.JsonPatchConflict):
            exc = kmock.KubernetesError(status=422, reason="Invalid", message=str(exc))
        elif isinstance(exc, kmock.KubernetesNotFoundError):
            exc = kmock.KubernetesError(status=404, reason="NotFound", message=exc.message)
        elif isinstance(exc, kmock.KubernetesError) and exc.status == 409:
            exc = kmock.KubernetesError(status=409, reason="AlreadyExists", message=exc.message)
        return await super()._render_error(exc)


def register_crds(emu: Emulator, crds: Iterable[dict[str, Any]]) -> None:
    """Serve the CRDs' resources in discovery (the emulator serves only what it is told about)."""
    for crd in crds:
        names = crd["spec"]["names"]
        for version in crd["spec"]["versions"]:
            subresources = set((version.get("subresources") or {}).keys())
            emu.resources[f"{crd['spec']['group']}/{version['name']}/{names['plural']}"] = kmock.ResourceInfo(
                kind=names["kind"], singular=names.get("singular"),
                namespaced=crd["spec"]["scope"] == "Namespaced",
                verbs={"get", "list", "watch", "create", "update", "patch", "delete", "deletecollection"},
                shortnames=set(names.get("shortNames", [])), subresources=subresources)


def load_crds(directory: Path) -> list[dict[str, Any]]:
    docs = [d for p in sorted(directory.glob("*.yaml")) for d in yaml.safe_load_all(p.read_text())]
    return [d for d in docs if d and d.get("kind") == "CustomResourceDefinition"]


class Cluster:
    """An emulated API server on 127.0.0.1:<random>, served from a background thread."""

    def __init__(self, crds: Iterable[dict[str, Any]]) -> None:
        self._crds = list(crds)
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self.emu: Emulator | None = None
        self.url = ""
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with Emulator() as emu, kmock.Server(emu) as server:
            emu.resources.load_bundled()
            register_crds(emu, self._crds)
            emu.objects["v1/namespaces", None, "default"] = {
                "apiVersion": "v1", "kind": "Namespace", "metadata": {"name": "default"}}
            self.emu, self.url = emu, str(server.url).rstrip("/")
            self._ready.set()
            await self._stop.wait()

    def __enter__(self) -> Cluster:
        self._thread.start()
        if not self._ready.wait(15):
            raise RuntimeError("emulator did not start")
        return self

    def __exit__(self, *exc: object) -> None:
        assert self._loop is not None and self._stop is not None
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(15)

    def kubeconfig(self, path: Path) -> Path:
        path.write_text(yaml.safe_dump({
            "apiVersion": "v1", "kind": "Config", "current-context": "emu",
            "clusters": [{"name": "emu", "cluster": {"server": self.url}}],
            "users": [{"name": "emu", "user": {"token": "emulator"}}],
            "contexts": [{"name": "emu",
                          "context": {"cluster": "emu", "user": "emu", "namespace": "default"}}],
        }))
        return path

    # -- a tiny sync client for the tests (the code under test uses its own clients)
    def api(self, method: str, path: str, body: Any = None,
            content_type: str = "application/merge-patch+json") -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method, headers={
            "Content-Type": "application/json" if method == "POST" else content_type,
            "User-Agent": USER_AGENT})
        try:
            with urllib.request.urlopen(req, timeout=10) as resp:
                return json.loads(resp.read() or b"null")
        except urllib.error.HTTPError as exc:
            if exc.code == 404:
                return None
            raise

    def get(self, resource: str, namespace: str | None, name: str) -> dict[str, Any] | None:
        """The stored object (or None), read straight from the emulator's memory."""
        assert self.emu is not None
        try:
            obj = self.emu.objects[resource, namespace, name]
        except KeyError:
            return None
        return None if obj.deleted else obj.raw

    def items(self, resource: str, namespace: str | None = None) -> Iterator[dict[str, Any]]:
        assert self.emu is not None
        wanted = kmock.resource(resource)
        for (res, ns, _), obj in list(self.emu.objects.items()):
            if res == wanted and (namespace is None or ns == namespace) and not obj.deleted:
                yield obj.raw

    def requests(self) -> list[rendering.Request]:
        assert self.emu is not None
        return list(self.emu)
