import pytest

from flowvla_bench.envs.suites import get_suite
from flowvla_bench.sim.bddl import load_bddl
from flowvla_bench.sim.scene import BDDLScene


@pytest.fixture(scope="session")
def spatial():
    return get_suite("libero_spatial")


@pytest.fixture(scope="session")
def drawer_scene(spatial):
    """The Spatial task whose bowl starts in the open top drawer (has every fixture)."""
    index = spatial.task_names.index(
        "pick_up_the_black_bowl_in_top_drawer_and_place_it_on_the_plate")
    scene = BDDLScene(load_bddl(spatial.task_files[index]))
    yield scene
    scene.close()
