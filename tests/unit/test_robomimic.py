"""robomimic HDF5 layout, round trip, masks and concurrent appends."""

from __future__ import annotations

import json
import multiprocessing as mp
from pathlib import Path

import h5py
import numpy as np
import pytest

from dataset.episode import Episode, compute_metrics
from dataset.robomimic import (
    DemoFileWriter,
    env_args,
    make_env_args,
    read_demo_infos,
    read_demos,
    read_mask,
    write_mask,
)

ENV = make_env_args("cobalt-lift", 2, {"slots": 4})
XML = "<mujoco><worldbody/></mujoco>"


def synthetic_episode(n: int = 5, seed: int = 0, image: bool = True, **meta: object) -> Episode:
    rng = np.random.default_rng(seed)
    t = 100.0 + np.cumsum(rng.uniform(0.04, 0.06, n))
    obs = {"eef_pos": rng.normal(size=(n, 3)), "eef_quat": np.tile([1.0, 0, 0, 0], (n, 1))}
    if image:
        obs["agentview_image"] = rng.integers(0, 255, size=(n, 8, 8, 3), dtype=np.uint8)
    success = np.zeros(n, dtype=bool)
    success[-2:] = True
    fields = dict(task="lift", operator="alice", device="keyboard", region="eu", session="s1",
                  model_file=XML, start_time=float(t[0]) - 0.1, end_time=float(t[-1]), success=True)
    fields.update(meta)
    ep = Episode(
        actions=rng.uniform(-1, 1, (n, 4)), states=rng.normal(size=(n, 6)), obs=obs,
        rewards=success.astype(float), successes=success, client_sent=t - 0.03,
        gateway_received=t - 0.02, worker_applied=t, raw_actions=rng.normal(size=(n, 7)),
        **fields,  # type: ignore[arg-type]
    )
    ep.metrics = compute_metrics(ep)
    return ep


def test_layout_matches_robomimic(tmp_path: Path) -> None:
    path = tmp_path / "demos.hdf5"
    w = DemoFileWriter(path, ENV)
    e0, e1 = synthetic_episode(5, 0), synthetic_episode(7, 1, operator="bob")
    assert w.append_demo(e0) == "demo_0"
    assert w.append_demo(e1) == "demo_1"
    with h5py.File(path, "r") as f:
        data = f["data"]
        assert data.attrs["total"] == 12
        assert json.loads(data.attrs["env_args"]) == ENV
        # robomimic reads "type" (env_utils.get_env_type), not "env_type"
        assert set(json.loads(data.attrs["env_args"])) == {"env_name", "type", "env_kwargs"}
        g = data["demo_1"]
        assert g.attrs["num_samples"] == 7
        assert g.attrs["model_file"] == XML
        assert g.attrs["operator"] == "bob" and bool(g.attrs["success"]) and not g.attrs["interrupted"]
        assert g["actions"].shape == (7, 4) and g["states"].shape == (7, 6)
        assert g["rewards"].shape == (7,) and list(g["dones"][()]) == [0] * 6 + [1]
        np.testing.assert_array_equal(g["next_obs/eef_pos"][:-1], g["obs/eef_pos"][1:])
        np.testing.assert_array_equal(g["next_obs/eef_pos"][-1], g["obs/eef_pos"][-1])
        assert g["obs/agentview_image"].dtype == np.uint8
        assert set(g["timestamps"]) == {"client_sent", "gateway_received", "worker_applied"}
        assert "timestamps" not in g["obs"]
        assert g["raw_actions"].shape == (7, 7)
        assert g.attrs["metric_path_length_m"] == pytest.approx(e1.metrics["path_length_m"])
    assert env_args(path) == ENV


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "demos.hdf5"
    ep = synthetic_episode(6, 3)
    ep.extra_attrs["seed"] = 7
    DemoFileWriter(path, ENV).append_demo(ep)
    [(name, back)] = list(read_demos(path))
    assert name == "demo_0"
    for k in ("actions", "states", "rewards", "successes", "client_sent", "worker_applied", "raw_actions"):
        np.testing.assert_array_equal(getattr(back, k), getattr(ep, k))
    for k in ep.obs:
        np.testing.assert_array_equal(back.obs[k], ep.obs[k])
    assert (back.operator, back.task, back.episode_id, back.model_file) == (
        ep.operator, ep.task, ep.episode_id, ep.model_file)
    assert back.metrics == pytest.approx(ep.metrics, nan_ok=True)
    assert back.extra_attrs["seed"] == 7
    [info] = read_demo_infos(path)
    assert info.num_samples == 6 and info.get("path_length_m") == pytest.approx(ep.metrics["path_length_m"])


def test_a_demo_stores_the_types_h5py_would_store(tmp_path: Path) -> None:
    """The writer makes its attributes and small datasets in h5py's low-level calls: each must hold
    what `attrs[k] = value` / `create_dataset(k, data=arr)` store for the same Python value, so
    robomimic (h5py) and every other reader see the file as before."""
    path = tmp_path / "demos.hdf5"
    ep = synthetic_episode(6, 3)
    ep.extra_attrs.update(seed=7, note="ünïcode", flag=True, weights=np.arange(3.0), big=2**40)
    long = synthetic_episode(700, 4, image=False)  # its states (700 x 6 float64) exceed the compact limit
    w = DemoFileWriter(path, ENV, compression="gzip")
    w.append_demo(ep)
    w.append_demo(long)
    with h5py.File(path, "r") as f, h5py.File(tmp_path / "reference.hdf5", "w") as ref:
        g = f["data/demo_0"]
        assert len(g.attrs) == 14 + len(ep.metrics) + 5  # the fixed ones, the metrics, the extras
        for key, value in g.attrs.items():
            assert not isinstance(value, bytes), key  # str is stored as UTF-8 variable-length text
            ref.attrs[key] = value.item() if isinstance(value, np.generic) else value
            assert g.attrs.get_id(key).dtype == ref.attrs.get_id(key).dtype, key
            assert g.attrs.get_id(key).shape == ref.attrs.get_id(key).shape, key
        assert g.attrs["note"] == "ünïcode" and g.attrs["big"] == 2**40 and g.attrs["flag"] is np.True_
        np.testing.assert_array_equal(g.attrs["weights"], np.arange(3.0))

        def same_as_source(name: str, obj: object) -> None:
            if isinstance(obj, h5py.Dataset):
                ref.create_dataset(name, data=obj[()])
                assert obj.dtype == ref[name].dtype and obj.shape == ref[name].shape, name

        g.visititems(same_as_source)
        np.testing.assert_array_equal(g["actions"][()], ep.actions)
        assert g["states"].id.get_create_plist().get_layout() == h5py.h5d.COMPACT
        assert g["obs/agentview_image"].compression == "gzip"  # images keep their compression
        assert f["data/demo_1/states"].id.get_create_plist().get_layout() == h5py.h5d.CONTIGUOUS
        np.testing.assert_array_equal(f["data/demo_1/states"][()], long.states)


def test_mask_is_byte_strings(tmp_path: Path) -> None:
    path = tmp_path / "demos.hdf5"
    w = DemoFileWriter(path, ENV)
    for i in range(3):
        w.append_demo(synthetic_episode(3, i, image=False))
    write_mask(path, "better", ["demo_0", "demo_2"])
    write_mask(path, "better", ["demo_2"])  # replace
    with h5py.File(path, "r") as f:
        ds = f["mask/better"]
        assert ds.dtype.kind == "S"
        assert [n.decode() for n in ds[()]] == ["demo_2"]  # how robomimic decodes them
    assert read_mask(path, "better") == ["demo_2"]


def test_dedupe_by_episode_id(tmp_path: Path) -> None:
    path = tmp_path / "demos.hdf5"
    w = DemoFileWriter(path, ENV)
    ep = synthetic_episode(3, 0, image=False)
    assert w.append_demo(ep) == "demo_0"
    assert w.append_demo(ep, dedupe=True) == "demo_0"
    assert len(read_demo_infos(path)) == 1


def test_demo_names_continue_from_a_file_written_without_next_demo(tmp_path: Path) -> None:
    """Files from before `next_demo` (or from a tool that does not keep it) get the next name after
    their highest demo, and keep it from then on."""
    path = tmp_path / "demos.hdf5"
    w = DemoFileWriter(path, ENV)
    for i in range(3):
        w.append_demo(synthetic_episode(3, i, image=False))
    with h5py.File(path, "a") as f:
        del f["data"].attrs["next_demo"]
        del f["data"]["demo_1"]  # a gap: numbering follows the highest name, not the count
    assert w.append_demo(synthetic_episode(3, 5, image=False)) == "demo_3"
    with h5py.File(path, "r") as f:
        assert f["data"].attrs["next_demo"] == 4


def test_a_demo_added_by_another_tool_is_never_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "demos.hdf5"
    w = DemoFileWriter(path, ENV)
    w.append_demo(synthetic_episode(3, 0, image=False, operator="first"))
    with h5py.File(path, "a") as f:  # e.g. a merge script that copies a demo in and leaves next_demo
        f.copy(f["data/demo_0"], f["data"], name="demo_1")
        f.copy(f["data/demo_0"], f["data"], name="demo_2")
    assert w.append_demo(synthetic_episode(3, 1, image=False, operator="mine")) == "demo_3"
    assert [d.attrs["operator"] for d in read_demo_infos(path)] == ["first"] * 3 + ["mine"]


def test_a_deleted_demos_name_is_not_given_to_the_next_demo(tmp_path: Path) -> None:
    """A mask written before the deletion still names demo_1: it must not come to mean another demo."""
    path = tmp_path / "demos.hdf5"
    w = DemoFileWriter(path, ENV)
    w.append_demo(synthetic_episode(3, 0, image=False))
    w.append_demo(synthetic_episode(3, 1, image=False))
    write_mask(path, "kept", ["demo_1"])
    with h5py.File(path, "a") as f:
        del f["data"]["demo_1"]
    assert w.append_demo(synthetic_episode(3, 2, image=False)) == "demo_2"
    assert w.append_new([synthetic_episode(3, 3, image=False, episode_id="pulled")]) == ["demo_3"]


def _append_many(path: str, worker: int, count: int) -> None:
    w = DemoFileWriter(path, ENV)
    for i in range(count):
        w.append_demo(synthetic_episode(2 + worker, seed=10 * worker + i, image=False, operator=f"w{worker}"))


def test_concurrent_writers_keep_numbering_and_total(tmp_path: Path) -> None:
    path = str(tmp_path / "demos.hdf5")
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=_append_many, args=(path, k, 4)) for k in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(30)
        assert p.exitcode == 0
    infos = read_demo_infos(path)
    assert [d.name for d in infos] == [f"demo_{i}" for i in range(12)]
    with h5py.File(path, "r") as f:
        assert f["data"].attrs["total"] == sum(d.num_samples for d in infos) == 4 * (2 + 3 + 4)
    assert sorted({d.attrs["operator"] for d in infos}) == ["w0", "w1", "w2"]


SLIDER = """
<mujoco>
  <option timestep="0.01"/>
  <worldbody>
    <body><joint name="x" type="slide" axis="1 0 0"/><geom size="0.1" mass="1"/></body>
  </worldbody>
  <actuator><motor joint="x"/></actuator>
</mujoco>
"""


def test_replay_divergence_of_recorded_states() -> None:
    mujoco = pytest.importorskip("mujoco")
    from dataset.replay import get_sim_state, replay_divergence

    def step(model: object, data: object, action: np.ndarray) -> None:
        data.ctrl[:] = action  # type: ignore[attr-defined]
        mujoco.mj_step(model, data)

    model = mujoco.MjModel.from_xml_string(SLIDER)
    data = mujoco.MjData(model)
    actions = np.sin(np.arange(30) * 0.3)[:, None]
    states = []
    for a in actions:
        states.append(get_sim_state(model, data))
        step(model, data, a)
    states = np.array(states)
    assert replay_divergence(SLIDER, states, actions, step) == 0.0
    tampered = actions.copy()
    tampered[10] += 1.0
    assert replay_divergence(model, states, tampered, step) > 1e-4
