"""The gateway's static pages: short addresses map to their files, nothing leaves gateway/web/."""

from __future__ import annotations

from gateway.routes import static


def test_devices_address_serves_the_device_test_page() -> None:
    r = static("/devices")
    assert r.status_code == 200
    assert b"check your devices" in r.body
    assert r.headers["Content-Type"] == "text/html"


def test_root_serves_the_client_and_paths_cannot_escape() -> None:
    assert b"Cobalt teleoperation" in static("/").body
    assert static("/../routes.py").status_code == 404
    assert static("/devices/../../routes.py").status_code == 404
