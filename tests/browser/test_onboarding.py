"""One study participant through the web client's onboarding view and questionnaires, in real headless
Chromium against a secured gateway (gating + study file), real workers (calib_position,
eval_position, lift) and Redis (same namespace harness as test_web_client.py):

- the participant sees the consent first (no join form; the gateway refuses a join with
  `consent_required`), agrees, then walks the study plan: start joins the current step, done, the
  page leaves and highlights the next; the questionnaires open at their step;
- the onboarding view shows calibration -> evaluation -> tasks, lift locked with what it needs, and
  the next step (calibration first); the study panel shows the plan and the consent text;
- "Join next" joins the calibration task; a keyboard attempt ended there is scored and the view
  shows it after Leave, with the evaluation as the next step;
- a scripted attempt on the evaluation (the same user and device, over its own WebSocket) passes it;
  after a refresh the view shows lift unlocked, and the participant joins lift from the view;
- the NASA-TLX form is answered and saved; an unanswered Likert form gets `invalid_survey` beside
  it, answered it is saved; both are in Redis with the user.

Screenshot: COBALT_UPDATE_SCREENSHOT=1 writes docs/onboarding.png (docs/curriculum.md shows it).
"""

from __future__ import annotations

import asyncio
import os
import shutil
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import redis

from gateway.auth import create_token
from protocol import profile, survey
from protocol.keys import user_attempts, user_consent, user_surveys
from tests.browser.harness import ROOT, chromium, first_page, in_netns, persistent_context

USER = "olga"
STUDY = f"""
[study]
name = "onboard"
devices = ["keyboard"]
participants = ["{USER}", "someone-else"]
eval_tasks = ["eval_position"]
repetitions = 1
tasks = [{{ task = "lift", repetitions = 1 }}]
consent = "Your inputs are recorded for research."
[conditions.curriculum]
training = ["calib_position"]
[conditions.control]
[likert]
scale = 5
items = {{ easy = "The keyboard was easy to learn." }}
"""


@pytest.mark.timeout(300)
def test_participant_walks_calibration_evaluation_task_and_survey(
    request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    pytest.importorskip("playwright")
    chromium()
    if in_netns(request, 280):
        return
    _walk(request, tmp_path)


def _scripted_evaluation(url: str, token: str) -> dict:
    """The same participant passes eval_position with the keyboard, over its own WebSocket (a script
    stands in for a skilled hand: driving five targets by keys in a test would be slow and flaky)."""
    from worker.experts.ws import GatewayClient
    from worker.tasks import get_task

    out: dict = {}

    async def run() -> None:
        client = await GatewayClient.open(url, "eval_position", token=token, device="keyboard")
        try:
            res = await client.episode(get_task("eval_position").expert(seed=1), max_steps=900)
            out.update(res.metrics)
        finally:
            await client.close()

    thread = threading.Thread(target=lambda: asyncio.run(run()))  # Playwright's sync API owns this thread
    thread.start()
    thread.join(120)
    return out


def _join_refusal(url: str, token: str) -> str:
    """The same participant joins over its own WebSocket before agreeing: the gateway's error."""
    import json

    from websockets.sync.client import connect

    with connect(url) as ws:
        ws.send(json.dumps({"type": "hello", "token": token}))
        join = {"type": "join", "task": "eval_position", "region": "local", "device": "keyboard"}
        ws.send(json.dumps(join))
        while True:
            msg = json.loads(ws.recv(timeout=10))
            if msg["type"] == "error":
                return f"{msg['code']}: {msg['reason']}"


def _drive_and_end(page: Any) -> None:  # Playwright's Page
    """A short keyboard move, then "success": the episode ends as a scored attempt or a kept demo."""
    page.keyboard.down("KeyW")
    time.sleep(1.0)
    page.keyboard.up("KeyW")
    page.click("#success-btn")


def _walk(request: pytest.FixtureRequest, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    from cobalt.up import join_link
    from tests.integration.conftest import SECRET, make_platform

    gating = tmp_path / "gating.toml"
    gating.write_text('[tasks.lift]\nrequires = [{ task = "eval_position", min_score = 50 }]\n')
    study = tmp_path / "study.toml"
    study.write_text(STUDY)
    plat = make_platform(
        request.getfixturevalue("redis_server"),
        COBALT_ICE_LOOPBACK="1",
        COBALT_DATA_DIR=str(tmp_path),
        COBALT_RESET_SEED="0",
        COBALT_GATING_FILE=str(gating),
        COBALT_STUDY_FILE=str(study),
    )
    try:
        for task in ("calib_position", "eval_position", "lift"):
            plat.start_worker(f"w-{task}", 1, task=task)
        for task in ("calib_position", "eval_position", "lift"):
            plat.wait_workers(1, task=task)
        plat.start_gateway(open_mode=False)
        token = create_token(SECRET, USER, ["*"], 3600, time.time() - 1)
        with sync_playwright() as p:
            ctx = persistent_context(p, viewport={"width": 1100, "height": 1100})
            try:
                page = first_page(ctx)
                page.goto(join_link(plat.http_url, token).replace("/#", "/?device=keyboard#"))

                # --- consent first: the plan and its text, no join form, and the gateway refuses joins
                page.wait_for_selector("#study:not([hidden]) #study-agree:not([hidden])", timeout=15_000)
                assert page.inner_text("#study-consent") == "Your inputs are recorded for research."
                plan = page.inner_text("#study-plan")
                assert "b1 · keyboard: pre-test eval_position 0/1" in plan and "NASA-TLX" in plan
                assert page.is_hidden("#join") and page.is_hidden("#onboarding")
                assert page.query_selector(".study-start") is None
                assert _join_refusal(plat.ws_url, token).startswith("consent_required")
                page.click("#study-agree")
                page.wait_for_selector("#join:not([hidden])", timeout=10_000)

                # --- the view: calibration -> evaluation -> tasks, lift locked, calibration next
                page.wait_for_selector("#onboarding:not([hidden]) .ob-row", timeout=15_000)
                row = "#onboarding .ob-row[data-task={}]".format
                assert "todo" in page.get_attribute(row("calib_position"), "class")
                assert page.is_visible("#ob-evaluation .ob-row[data-task=eval_position]")
                lift = page.inner_text(row("lift"))
                assert "locked" in page.get_attribute(row("lift"), "class")
                assert "needs eval_position ≥ 50: no score yet" in lift, lift
                assert page.inner_text("#ob-next").startswith("Next: calib_position")
                assert "0 of 2 curriculum steps tried" in page.inner_text("#ob-summary")

                # --- the plan's steps: start joins the current step's task; done, the next follows
                current = "#study-plan li.current"
                steps = (("eval_position", "training calib_position"), ("calib_position", "post-test"))
                for task, then in steps:
                    assert f"{task} 0/1" in page.inner_text(current)
                    page.click(".study-start")
                    page.wait_for_function(
                        f"window.cobalt.assigned?.task === '{task}' && window.cobalt.lastState",
                        timeout=20_000,
                    )
                    assert page.input_value("#device") == "keyboard"
                    assert page.is_hidden("#onboarding") and page.is_hidden("#study")
                    _drive_and_end(page)
                    page.wait_for_selector("#study:not([hidden])", timeout=15_000)  # left by itself
                    page.wait_for_function(
                        f"document.querySelector('{current}')?.textContent.includes('{then}')", timeout=10_000
                    )
                assert "eval_position 1/1 ✓" in page.inner_text("#study-plan li.done")
                page.wait_for_function(
                    "document.querySelector('.ob-row[data-task=calib_position]')?.classList.contains('done')",
                    timeout=15_000,
                )
                assert "1 attempt" in page.inner_text(row("calib_position"))
                assert page.inner_text("#join-msg") == ""  # no command went out after the leave

                # --- lift refused before the evaluation is passed: the reason, and the view stays
                page.click(row("lift"))
                assert page.input_value("#task") == "lift"
                page.click("#join-btn")
                page.wait_for_function(
                    "document.getElementById('join-msg').textContent.startsWith('not_qualified')",
                    timeout=15_000,
                )

                # --- a passed post-test (scripted: the same user, consent stored with them) unlocks
                # lift, and the plan counts it from the profile: the next step is lift
                metrics = _scripted_evaluation(plat.ws_url, token)
                assert metrics.get("score", 0) >= 50, metrics
                page.click("#ob-refresh")
                page.wait_for_function(
                    "document.querySelector('.ob-row[data-task=lift]')?.classList.contains('unlocked')",
                    timeout=15_000,
                )
                assert f"eval_position {metrics['score']:.0f} ≥ 50" in page.inner_text(row("lift"))
                assert "every task is unlocked with keyboard" in page.inner_text("#ob-next")
                assert page.is_hidden("#ob-join-next")
                page.wait_for_function(
                    f"document.querySelector('{current}')?.textContent.includes('task lift 0/1')",
                    timeout=10_000,
                )
                page.click(".study-start")
                page.wait_for_function(
                    "window.cobalt.assigned?.task === 'lift' && window.cobalt.lastState", timeout=20_000
                )
                _drive_and_end(page)  # the operator's "success": a kept demo, the step's one repetition

                # --- the questionnaires open at their step: NASA-TLX saved; Likert refused until answered
                page.wait_for_selector("#survey-form:not([hidden]) input[name=mental]", timeout=15_000)
                assert "NASA-TLX" in page.inner_text(current)
                page.eval_on_selector(
                    "input[name=mental]", "e => { e.value = 70; e.dispatchEvent(new Event('input')); }"
                )
                page.screenshot(path=str(tmp_path / "onboarding.png"), full_page=True)
                page.click("#survey-submit")
                page.wait_for_function(
                    "document.getElementById('study-plan').textContent.includes('NASA-TLX ✓ saved')",
                    timeout=10_000,
                )
                page.wait_for_selector("#survey-form:not([hidden]) input[name=likert-easy]", timeout=10_000)
                page.click("#survey-submit")  # nothing chosen
                page.wait_for_function(
                    "document.getElementById('survey-msg').textContent.startsWith('invalid_survey')",
                    timeout=10_000,
                )
                assert "missing easy" in page.inner_text("#survey-msg")
                page.check("input[name=likert-easy][value='4']")
                page.click("#survey-submit")
                page.wait_for_function(
                    "document.getElementById('study-plan').textContent.includes('Likert questionnaire ✓')",
                    timeout=10_000,
                )
                assert page.inner_text("#study-next") == "Study complete — thank you."
            finally:
                ctx.close()
    finally:
        plat.stop()
    if os.environ.get("COBALT_UPDATE_SCREENSHOT") == "1":
        shutil.copy(tmp_path / "onboarding.png", ROOT / "docs" / "onboarding.png")

    r = redis.Redis.from_url(plat.redis_url)
    records = survey.decode_all(r.lrange(user_surveys(USER), 0, -1))
    assert [(s.kind, s.block, s.device) for s in records] == [
        ("nasa_tlx", "b1", "keyboard"),
        ("likert", "b1", "keyboard"),
    ]
    assert records[0].ratings["mental"] == 70 and records[0].ratings["effort"] == 50
    assert records[1].answers == {"easy": 4}
    attempts = profile.decode_attempts(r.lrange(user_attempts(USER), 0, -1))
    assert [(a.task, a.device) for a in attempts] == [
        ("eval_position", "keyboard"),  # the pre-test, in the page
        ("calib_position", "keyboard"),
        ("eval_position", "keyboard"),  # the post-test, scripted
    ]
    assert b"Your inputs are recorded" in r.hget(user_consent(USER), "onboard")
