"""Records every slot's episodes: a crash-safe journal per episode, a stored demo when it ends.

Each applied step is appended to the slot's journal before the tick publishes its state, so a state
the client has seen is never lost to a worker crash (the journal write is in the page cache; the
once-a-second fsync that bounds a power loss runs on a `dataset.journal.Syncer` thread). Ending
an episode writes the end frame on a background thread, off the 20 Hz tick, which hands the journal
to a demo-writing child process (metrics, then the sink: worker/demo_writer.py says why). The sink is the
local robomimic file `<data_dir>/<task>-<run>.hdf5` (`cobalt up`), or, with a storage URL, one object
per episode in durable storage (`dataset.storage`); either way the journal is deleted only once the
sink confirmed the episode, and a failed upload leaves it for the next sweep.

A journal the disk refuses (full, or failing: any OSError of its create or of a step's write) ends
that episode's recording, not the worker: the operator keeps driving, no more steps go to the
journal, and at the episode's end what it holds is let go for the next sweep (an interrupted demo,
once the sink has room), or deleted if the episode would not have been kept anyway (discarded,
idle); the episode's `episode_end` says `kept` false with `error` "recording_failed: ...", and the
next episode tries a new journal. `cobalt_worker_recording_failures_total` counts such episodes.

A demo the sink cannot store when the episode ends (the demo-writing process died, or durable
storage refused it past its retries) keeps its journal, end frame and the operator's verdict
included, for a later sweep; the operator is told at once: `kept` false, `error`
"recording_pending: ...".
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dataset.episode import compute_metrics
from dataset.journal import SUFFIX as JOURNAL_SUFFIX
from dataset.journal import Journal, StepRows, Syncer, save_model
from dataset.keep import keep_episode, step_moves
from dataset.model import StoredModel
from dataset.robomimic import make_env_args
from protocol.backoff import Backoff
from worker.demo_writer import DemoPending, DemoWriterProcess, Sink, SweptAttempt
from worker.metrics import RECORDING_FAILURES

log = logging.getLogger("cobalt.worker.recorder")
# robot0_eef_quat is xyzw (robosuite); jitter on simulation time (docs/metrics.md).
_arm_metrics = functools.partial(compute_metrics, quat_order="xyzw", sim_time=True)
# The metrics of one arm's motion; the others (time, latency, loop jitter, success) are the session's.
ARM_METRICS = ("path_length_m", "rotation_length_rad", "jitter_trans_mps2", "jitter_rot_radps2")


def metrics_fn(ep: Any) -> dict[str, float]:
    """The episode's metrics (docs/metrics.md) from robot0's pose, plus `robot<i>_<metric>` of each
    further arm's motion for a multi-arm task (the unprefixed motion metrics are robot0's)."""
    out = _arm_metrics(ep, pos_key="robot0_eef_pos", quat_key="robot0_eef_quat")
    i = 1
    while f"robot{i}_eef_pos" in ep.obs:
        arm = _arm_metrics(ep, pos_key=f"robot{i}_eef_pos", quat_key=f"robot{i}_eef_quat")
        out.update({f"robot{i}_{k}": arm[k] for k in ARM_METRICS})
        i += 1
    if i > 1:  # and robot0's under its own name too, so per-arm filters read alike
        out.update({f"robot0_{k}": out[k] for k in ARM_METRICS})
    return out


DRAIN_S = 120.0  # within the pod's terminationGracePeriodSeconds (300 s)


@dataclass
class Open:
    journal: Journal | None  # None: the disk refused to create it
    session: str
    episode: int
    succeeded: bool = False
    moved: bool = False  # the operator commanded motion (dataset.keep decides what is kept)
    gripper0: float | np.ndarray | None = None  # the gripper command of the first step (per arm)
    error: str = ""  # why the episode is not (or no longer) recorded: the journal's OSError


EpisodeDone = Callable[[str, int, dict[str, Any]], None]
ScoreFn = Callable[[Any, np.ndarray], dict[str, float]]  # worker.tasks.ScoreFn: (obs by key, times s)


class Recorder:
    def __init__(
        self,
        data_dir: str | Path,
        task: str,
        region: str,
        run: str,
        model_xml: str,
        env_kwargs: dict[str, Any],
        n_slots: int,
        on_episode: EpisodeDone | None = None,
        *,
        model: StoredModel | None = None,
        storage_url: str = "",
        description: str = "",
        drain_s: float | None = None,
        score_fn: ScoreFn | None = None,
        store_attempts: int = 6,
        on_swept_attempt: Callable[[SweptAttempt], None] | None = None,
    ) -> None:
        """`drain_s`: how long `close` keeps retrying unconfirmed uploads before the process may exit
        (default 120 s with a storage URL, whose journals may sit on a pod-local disk; 0 without).
        `store_attempts`: tries of each upload before its journal is left for the next sweep.
        Demos are written by a child process (worker/demo_writer.py); a curriculum `score_fn` is the
        task's own (`TaskSpec.score`), which the child takes from the task registry by name.
        `on_swept_attempt` hears (on the recorder's thread) of each scored attempt whose demo a sweep
        stored: one its operator was told is `recording_pending`, not yet in their profile."""
        self.dir = Path(data_dir)
        self.journal_dir = self.dir / "journal"
        self.journal_dir.mkdir(parents=True, exist_ok=True)
        env_args = make_env_args(task, env_kwargs=env_kwargs)
        self.path: Path | str = storage_url or self.dir / f"{task}-{run}.hdf5"
        sink = Sink(str(self.path), env_args, storage=bool(storage_url), store_attempts=store_attempts)
        self._child = DemoWriterProcess(sink, metrics_fn, task, scored=score_fn is not None)
        # The exact model, once per worker: journals name it by hash, recovery reads it back.
        self.model_hash = save_model(self.journal_dir, model) if model is not None else ""
        self.description = description
        self.drain_s = (DRAIN_S if storage_url else 0.0) if drain_s is None else drain_s
        self.task, self.region, self.model_xml = task, region, model_xml
        self.open: list[Open | None] = [None] * n_slots
        self.on_episode = on_episode
        self.on_swept_attempt = on_swept_attempt
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="recorder")
        # The journals' periodic fsyncs run on the syncer's thread, never in the tick's record().
        self._syncer = Syncer()
        self._failing = False  # the last journal the disk was asked for was refused
        self._sweep()

    def sweep(self) -> None:
        """Finalize journals left by a dead worker sharing this data dir (live ones are locked)."""
        self._pool.submit(self._sweep)

    def _sweep(self) -> None:
        try:
            swept = self._child.sweep(self.journal_dir)
        except Exception:
            log.exception("sweeping leftover journals failed; the next sweep retries")
            return
        if swept.names:
            log.info("stored %d episode(s) left in journals into %s", len(swept.names), self.path)
        if swept.failure:
            log.error("sweeping leftover journals failed; the next sweep retries: %s", swept.failure)
        if self.on_swept_attempt is not None:
            for attempt in swept.attempts:  # scored attempts whose demo is stored only now
                self.on_swept_attempt(attempt)

    def start(self, slot: int, session: str, user: str, device: str, episode: int) -> None:
        try:
            journal: Journal | None = Journal(
                self.journal_dir,
                task=self.task,
                operator=user,
                device=device,
                region=self.region,
                session=session,
                model_file=self.model_xml,
                model_hash=self.model_hash,
                start_time=time.time(),
                extra_attrs={"episode_index": episode, "task_description": self.description},
                syncer=self._syncer,
            )
            error = ""
        except OSError as exc:
            journal, error = None, self._refused(session, exc)
        self.open[slot] = Open(journal, session, episode, error=error)
        if journal is not None and self._failing:
            self._failing = False
            log.info("journals can be written again (%s)", self.journal_dir)

    def _refused(self, session: str, exc: OSError) -> str:
        """The disk refused a journal: count it, log it (once until journals work again)."""
        RECORDING_FAILURES.labels(self.task, self.region).inc()
        if not self._failing:
            self._failing = True
            log.error("cannot record session %s's episode in %s: %s; teleoperation goes on unrecorded "
                      "until journals can be written again", session, self.journal_dir, exc)  # fmt: skip
        return f"recording_failed: {exc.strerror or exc}"

    def record(
        self,
        slot: int,
        *,
        action: np.ndarray,
        raw: np.ndarray,
        state: np.ndarray,
        obs: dict[str, np.ndarray],
        success: bool,
        times: tuple[float, float, float],
        target: dict[str, np.ndarray] | None = None,
        moved: bool | None = None,
    ) -> None:
        """One slot's step: `record_tick` of that slot alone. `moved`: whether the operator has
        commanded motion this episode, from a caller whose actions are not worker/actions.py's deltas
        (the robot station records absolute targets); None: judged from `action` (dataset.keep.step_moves)."""
        self.record_tick(
            [slot],
            actions=np.asarray(action)[None],
            raw=np.asarray(raw)[None],
            states=np.asarray(state)[None],
            obs={k: np.asarray(v)[None] for k, v in obs.items()},
            success=[success],
            times=[times],
            target=None if target is None else {k: np.asarray(v)[None] for k, v in target.items()},
            moved=None if moved is None else [moved],
        )

    def record_tick(
        self,
        slots: Sequence[int],
        *,
        actions: np.ndarray,
        raw: np.ndarray,
        states: np.ndarray,
        obs: Mapping[str, np.ndarray],
        success: Sequence[bool] | np.ndarray,
        times: Sequence[tuple[float, float, float]] | np.ndarray,
        target: Mapping[str, np.ndarray] | None = None,
        moved: Sequence[bool] | None = None,
    ) -> None:
        """One tick's steps of `slots`: row j of every (k, ...) array is slots[j]'s. The rows are
        packed once for all of them (`dataset.journal.StepRows`), then each open journal writes its own."""
        f8 = np.float64
        columns = {"a": np.asarray(actions, dtype=f8), "s": np.asarray(states, dtype=f8), "raw": raw}
        columns.update({"o/" + k: v for k, v in obs.items()})
        columns.update({"tg/" + k: np.asarray(v, dtype=f8) for k, v in (target or {}).items()})
        ok = np.asarray(success, dtype=bool)
        rows = StepRows(columns, ok, ok, times)  # reward: 1 on a success step, as the demo's rewards
        for j, (slot, succeeded) in enumerate(zip(slots, ok.tolist(), strict=True)):
            rec = self.open[slot]
            if rec is None:
                continue
            rec.succeeded |= succeeded
            if moved is not None:
                rec.moved |= moved[j]
            elif not rec.moved:
                action = actions[j]
                if rec.gripper0 is None:  # every arm's first gripper command
                    rec.gripper0 = float(action[6]) if len(action) <= 7 else action[6::7].astype(float)
                rec.moved = step_moves(action, rec.gripper0)
            if rec.error or rec.journal is None:
                continue
            try:
                rec.journal.append_row(rows, j)
            except OSError as exc:  # the steps so far stay in the journal (finish says what becomes of them)
                rec.error = self._refused(rec.session, exc)

    def event(self, slot: int, **fields: str) -> None:
        """An episode event of the slot's open episode (pair/unpair), journaled between its steps."""
        rec = self.open[slot]
        if rec is not None and rec.journal is not None and not rec.error:
            try:
                rec.journal.append_event(time=time.time(), **fields)
            except OSError as exc:
                rec.error = self._refused(rec.session, exc)

    def finish(self, slot: int, reason: str, operator_success: str = "") -> Future[str | None] | None:
        """Close the slot's episode; the demo is written (or the episode dropped) in the background."""
        rec, self.open[slot] = self.open[slot], None
        if rec is None:
            return None
        if not keep_episode(reason, rec.moved):
            return self._pool.submit(self._drop, rec, reason)
        if rec.error:
            return self._pool.submit(self._let_go, rec, reason)
        extra = {"operator_success": float(operator_success == "1")} if operator_success else {}
        return self._pool.submit(self._commit, rec, reason, time.time(), extra)

    def _drop(self, rec: Open, reason: str) -> None:
        """A discarded or idle episode: its journal goes (unlinked while still locked, so a sweep in
        another process never turns it into a demo), and the operator is told it was not kept."""
        if rec.journal is not None:
            try:
                rec.journal.path.unlink(missing_ok=True)
            finally:
                rec.journal.close()
        self._tell(rec, reason)

    def _let_go(self, rec: Open, reason: str) -> None:
        """An episode the disk stopped recording: the steps its journal holds are left to the sweep
        (an interrupted demo once the sink has room; the end frame would not fit either)."""
        if rec.journal is not None:
            rec.journal.close()
        self._tell(rec, reason)

    def _tell(
        self,
        rec: Open,
        reason: str,
        extra: dict[str, float] | None = None,
        demo: str | None = None,
        metrics: dict[str, float] | None = None,
    ) -> None:
        """Tell the operator how the episode ended: the demo it became, or no demo (dropped, not
        recorded, or not stored yet: `error` says which); `extra` carries the operator's verdict
        where the journal kept it."""
        if self.on_episode is not None:
            summary = {
                "demo": demo,
                "kept": demo is not None,
                "reason": reason,
                "success": rec.succeeded,
                "operator_success": bool(extra["operator_success"]) if extra else None,
                "metrics": metrics or {},
                **({"error": rec.error} if rec.error else {}),
            }
            self.on_episode(rec.session, rec.episode, summary)

    def _commit(self, rec: Open, reason: str, end_time: float, extra: dict[str, float]) -> str | None:
        assert rec.journal is not None
        try:
            # The end frame carries `extra`: it survives a failed upload or a crash. The journal's
            # lock stays held (fd) from the end frame through the commit: no sweep takes it between.
            path = rec.journal.finish(success=rec.succeeded, end_time=end_time, end_reason=reason,
                                      close=False, extra_metrics=extra)
            name, metrics = self._child.commit(path, rec.journal._detach())
        except Exception as exc:
            rec.journal.close()  # if the end frame failed: release the lock, the sweep recovers it
            log.exception(
                "could not write the demo of session %s; its journal stays for recovery", rec.session
            )
            rec.error = f"recording_pending: {exc}"
            # measured but not stored: the operator hears the score the stored demo will carry
            self._tell(rec, reason, extra, metrics=exc.metrics if isinstance(exc, DemoPending) else None)
            return None
        # name None: the journal held no step (nothing to keep, and it is gone): told not kept
        self._tell(rec, reason, extra, name, metrics)
        return name

    def close(self, reason: str = "shutdown") -> None:
        """Finish every open episode, wait for the commits, then keep retrying journals whose upload
        failed for up to `drain_s` (a pod's disk may not outlive the pod)."""
        for slot in range(len(self.open)):
            self.finish(slot, reason)
        self._pool.shutdown(wait=True)
        self._syncer.stop()
        deadline = time.monotonic() + self.drain_s
        backoff = Backoff(base=0.5, cap=10.0)
        while self.pending_journals() and time.monotonic() < deadline:
            time.sleep(min(backoff.next(), max(0.0, deadline - time.monotonic())))
            self._sweep()
        left = self.pending_journals()
        if left:
            log.error(
                "%d episode(s) not yet stored; their journals stay in %s for the next worker",
                len(left),
                self.journal_dir,
            )
        self._child.close()

    def pending_journals(self) -> list[Path]:
        return sorted(self.journal_dir.glob(f"*{JOURNAL_SUFFIX}"))
