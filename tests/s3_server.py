"""A real S3-protocol server on loopback for the tests that store episodes (moto's server mode).

moto's `ThreadedMotoServer` speaks the S3 HTTP API; it stands in for AWS S3, MinIO or GCS's S3
interface, with s3fs/fsspec as the client exactly as a worker in a cluster uses them. Shared by the
storage tests (tests/integration/test_storage.py) and the robot station's (tests/robot/).
"""

from __future__ import annotations

import json
import uuid

import pytest
from moto.server import ThreadedMotoServer

from protocol.local import free_port


class S3Server:
    """moto's S3 server on a free loopback port; stop/start keeps its objects (an outage, not a wipe)."""

    def __init__(self) -> None:
        self.port = free_port()
        self.server: ThreadedMotoServer | None = None
        self.start()

    def start(self) -> None:
        self.server = ThreadedMotoServer(ip_address="127.0.0.1", port=self.port, verbose=False)
        self.server.start()

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    def options(self, port: int | None = None) -> dict:
        """s3fs storage options; botocore's and s3fs's own retries off so our backoff is what retries."""
        return {
            "endpoint_url": f"http://127.0.0.1:{port or self.port}",
            "key": "testing",
            "secret": "testing",
            "config_kwargs": {"retries": {"max_attempts": 1}, "connect_timeout": 2, "read_timeout": 30},
        }

    def bucket(self, monkeypatch: pytest.MonkeyPatch) -> str:
        """A fresh bucket, and COBALT_STORAGE_OPTIONS pointing at this server; returns its s3:// URL."""
        import s3fs

        name = f"cobalt-{uuid.uuid4().hex[:8]}"
        s3fs.S3FileSystem(skip_instance_cache=True, **self.options()).mkdir(name)
        monkeypatch.setenv("COBALT_STORAGE_OPTIONS", json.dumps(self.options()))
        return f"s3://{name}/runs/test"
