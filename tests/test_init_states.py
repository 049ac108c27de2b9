"""Fixed initial states: present for every task, tied to the task file, stable, facts hold."""

import numpy as np
import pytest

from flowvla_bench.envs.suites import INIT_STATES_PER_TASK
from flowvla_bench.sim.bddl import load_bddl
from flowvla_bench.sim.init_states import _stable, load_init_states, task_digest
from flowvla_bench.sim.scene import BDDLScene


@pytest.mark.parametrize("index", range(10))
def test_every_task_has_50_stable_states(spatial, index):
    scene = BDDLScene(load_bddl(spatial.task_files[index]))
    try:
        states = load_init_states(spatial.init_states_file(index), scene)
        assert states.shape[0] == INIT_STATES_PER_TASK
        assert len({s.tobytes() for s in states}) == INIT_STATES_PER_TASK, "duplicate states"
        for i in (0, 17, 49):
            scene.reset()
            scene.sim.set_state_from_flattened(states[i])
            scene.sim.forward()
            assert _stable(scene) is None, f"state {i} of task {index}: {_stable(scene)}"
    finally:
        scene.close()


def test_stale_states_are_refused(spatial, drawer_scene, tmp_path):
    other = spatial.init_states_file(0)
    with pytest.raises(ValueError, match="different task file"):
        load_init_states(other, drawer_scene)
    with pytest.raises(FileNotFoundError, match="init-states"):
        load_init_states(tmp_path / "missing.init.npz", drawer_scene)


def test_generation_is_deterministic(drawer_scene):
    from flowvla_bench.sim.init_states import generate_init_states

    a, _ = generate_init_states(drawer_scene, 2, seed=11)
    b, _ = generate_init_states(drawer_scene, 2, seed=11)
    assert np.array_equal(a, b)
    assert len(task_digest(drawer_scene)) == 16


def test_suite_digest_sees_a_moved_fixture(spatial, monkeypatch, tmp_path):
    """A fixture's pose lives in the model, not in the state vector: states made for a
    different layout (the file's task digest) give the suite another digest."""
    from flowvla_bench.envs.suites import Suite

    copies = []
    for index in range(len(spatial.task_files)):
        copies.append(tmp_path / f"{index}.npz")
        copies[-1].write_bytes(spatial.init_states_file(index).read_bytes())
    monkeypatch.setattr(Suite, "init_states_file", lambda self, index: copies[index])
    before = spatial.init_states_digest()
    with np.load(copies[3]) as f:
        states, seed = f["states"], f["seed"]
    np.savez_compressed(copies[3], states=states, digest="0123456789abcdef", seed=seed)
    assert spatial.init_states_digest() != before


def test_digest_records_fitted_scales(drawer_scene):
    """States made for shrunk objects never pass for full-size ones' (and a scene with no
    fitted object keeps the digest it had before fitting existed)."""
    assert drawer_scene.scales == {}
    before = task_digest(drawer_scene)
    drawer_scene.scales = {"plate_1": 0.8}
    try:
        assert task_digest(drawer_scene) != before
    finally:
        drawer_scene.scales = {}
    assert task_digest(drawer_scene) == before
