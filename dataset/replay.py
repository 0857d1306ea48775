"""Round-trip validation: replay recorded actions from the recorded initial state.

`replay_divergence` restores `states[0]` into a fresh MjData, applies `actions[0..T−2]` one at a time
with the caller's `step_fn` (the worker's controller + `mj_step`, so this module needs no worker
import), and after each step compares the simulator state with the recorded `states[t+1]`. It
returns the maximum absolute difference over all steps and state entries (0 for a single-step
demo). MuJoCo is deterministic on one machine and build, so a faithful recording replays to ~0; a
large value means dropped steps, a state recorded at the wrong moment, or a different model.

States are MuJoCo's `mj_getState(..., state_spec())` vectors. This module is the one definition of
the recorded state: the worker's engine reads and restores states with `state_spec`,
`get_sim_state` and `set_sim_state`, so recording and replay cannot disagree.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

StepFn = Callable[[Any, Any, np.ndarray], None]  # (model, data, action) -> None, advances data
StateFn = Callable[[Any, Any], np.ndarray]
SetStateFn = Callable[[Any, Any, np.ndarray], None]


def state_spec() -> Any:
    """mjSTATE_FULLPHYSICS: time, qpos, qvel, act, history, plugin state (robomimic `states`)."""
    import mujoco

    return mujoco.mjtState.mjSTATE_FULLPHYSICS


def get_sim_state(model: Any, data: Any) -> np.ndarray:
    """The state vector Cobalt records: mj_getState with mjSTATE_FULLPHYSICS (time, qpos, qvel,
    act, history, plugin state)."""
    import mujoco

    spec = state_spec()
    out = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, out, spec)
    return out


def set_sim_state(model: Any, data: Any, state: np.ndarray) -> None:
    """Inverse of `get_sim_state`, followed by mj_forward so derived quantities are consistent."""
    import mujoco

    mujoco.mj_setState(model, data, np.asarray(state, dtype=np.float64), state_spec())
    mujoco.mj_forward(model, data)


def replay_divergence(
    model_xml_or_model: str | Any,
    states: ArrayLike,
    actions: ArrayLike,
    step_fn: StepFn,
    *,
    get_state: StateFn = get_sim_state,
    set_state: SetStateFn = set_sim_state,
    make_data: Callable[[Any], Any] | None = None,
) -> float:
    """max_t max_i |state_replayed(t+1)_i − states[t+1]_i| after restoring states[0]."""
    states = np.asarray(states, dtype=np.float64)
    actions = np.asarray(actions, dtype=np.float64)
    if len(states) != len(actions):
        raise ValueError(f"{len(states)} states but {len(actions)} actions")
    if len(states) == 0:
        return 0.0
    model = model_xml_or_model
    if isinstance(model, str):
        import mujoco

        model = mujoco.MjModel.from_xml_string(model)
    if make_data is None:
        import mujoco

        make_data = mujoco.MjData
    data = make_data(model)
    set_state(model, data, states[0])
    worst = 0.0
    for t in range(len(states) - 1):
        step_fn(model, data, actions[t])
        got = get_state(model, data)
        worst = max(worst, float(np.max(np.abs(got - states[t + 1]))))
    return worst
