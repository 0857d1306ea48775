"""Episode events in a journal (a paired device starting/stopping to drive an arm) reach the demo."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dataset.journal import EVENTS_ATTR, Journal, read_journal


def test_events_are_kept_in_order_with_the_step_they_came_before(tmp_path: Path) -> None:
    j = Journal(tmp_path, session="s1", task="two_arm_lift")
    j.append_step(action=np.zeros(7), state=np.zeros(3))
    j.append_event(op="pair", arm="left", user="ada", device="phone", time=1.0)
    j.append_step(action=np.zeros(7), state=np.zeros(3))
    j.append_step(action=np.zeros(7), state=np.zeros(3))
    j.append_event(op="unpair", arm="left", time=2.0)
    j.finish(success=False, end_time=3.0, end_reason="end")
    ep, ended = read_journal(j.path)
    assert ended and ep.num_samples == 3
    events = json.loads(str(ep.extra_attrs[EVENTS_ATTR]))
    assert events == [
        {"step": 1, "op": "pair", "arm": "left", "user": "ada", "device": "phone", "time": 1.0},
        {"step": 3, "op": "unpair", "arm": "left", "time": 2.0},
    ]


def test_an_episode_without_events_has_no_events_attribute(tmp_path: Path) -> None:
    j = Journal(tmp_path, session="s1", task="lift")
    j.append_step(action=np.zeros(7), state=np.zeros(3))
    j.finish(success=False, end_time=1.0)
    ep, _ = read_journal(j.path)
    assert EVENTS_ATTR not in ep.extra_attrs
