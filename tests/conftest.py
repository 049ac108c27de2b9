import pytest

from flowvla_bench.envs.suites import get_suite
from flowvla_bench.sim.bddl import load_bddl
from flowvla_bench.sim.scene import BDDLScene


@pytest.fixture(scope="session")
def spatial():
    return get_suite("libero_spatial")


@pytest.fixture(scope="session")
def drawer_index(spatial):
    """The Spatial task whose bowl starts in the open top drawer (it has every fixture)."""
    return spatial.task_names.index(
        "pick_up_the_black_bowl_in_top_drawer_and_place_it_on_the_plate")


@pytest.fixture(scope="session")
def drawer_scene(spatial, drawer_index):
    scene = BDDLScene(load_bddl(spatial.task_files[drawer_index]))
    yield scene
    scene.close()
