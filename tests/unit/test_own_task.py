"""Bring your own task: the example package of docs/tasks.md, found through its entry point."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from worker import tasks
from worker.experts.driver import InProcessDriver

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "docs" / "examples" / "cobalt_example_tasks"


@pytest.fixture
def installed_example(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The example package importable, with the entry-point metadata pip would write (no pip run)."""
    dist = tmp_path / "cobalt_example_tasks-0.1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: cobalt-example-tasks\nVersion: 0.1.0\n")
    (dist / "entry_points.txt").write_text("[cobalt.tasks]\nbutton = cobalt_example_tasks.button:TASK\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(EXAMPLE))
    yield
    tasks.TASKS.pop("button", None)
    sys.modules.pop("cobalt_example_tasks.button", None)


def test_the_example_task_is_discovered_and_its_expert_succeeds(installed_example: None) -> None:
    tasks.discover(force=True)
    task = tasks.get_task("button")
    assert task.source == "cobalt_example_tasks.button:TASK"
    assert set(task.cameras) == {"front", "wrist"}
    with InProcessDriver(task) as driver:
        for seed in range(3):
            driver.reset(seed)
            assert not driver.env.success(0)
            r = driver.run(task.expert(seed=seed), seed=seed, max_steps=200)
            assert r.success and r.first_step_of_stage() == sorted(r.first_step_of_stage())


def test_docs_tasks_md_shows_the_example_as_it_is() -> None:
    doc = (ROOT / "docs" / "tasks.md").read_text()
    source = (EXAMPLE / "cobalt_example_tasks" / "button.py").read_text()
    assert source.strip() in doc
    assert (EXAMPLE / "pyproject.toml").read_text().split("[project.entry-points")[1].strip() in doc
