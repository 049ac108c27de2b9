"""LiberoObject: grocery stand-ins told apart by look, the basket region, the expert."""

import itertools

import numpy as np
import pytest

from flowvla_bench.envs.task_env import TaskSuiteEnv
from flowvla_bench.sim.init_states import HOLD
from flowvla_bench.sim.objects import CATEGORIES, object_info
from flowvla_bench.sim.objects.groceries import CATEGORIES as GROCERY_CATEGORIES
from flowvla_bench.sim.predicates import inside

ITEMS = sorted(set(GROCERY_CATEGORIES) - {"basket"})
# Every category LIBERO's libero_object files declare.
LIBERO_OBJECT_CATEGORIES = (
    "alphabet_soup", "basket", "bbq_sauce", "butter", "chocolate_pudding", "cream_cheese",
    "ketchup", "milk", "orange_juice", "salad_dressing", "tomato_sauce")
MAX_GRASP_WIDTH = 0.065  # m; the Panda's fingers open to about 8 cm


def _visual_geoms(category: str) -> list[tuple[str, tuple, tuple]]:
    """(type, size, rgba) of each visual geom of a freshly built object."""
    obj = object_info(category).build("probe")
    return [(g.get("type"), tuple(np.round([float(v) for v in g.get("size").split()], 4)),
             tuple(np.round([float(v) for v in g.get("rgba").split()], 3)))
            for g in obj.get_obj().iter("geom") if g.get("name", "").endswith("_vis")]


def test_every_libero_object_category_resolves():
    for category in LIBERO_OBJECT_CATEGORIES:
        assert category in CATEGORIES, f"LIBERO category {category!r} has no stand-in"


def test_ten_grocery_items_have_distinct_look_signatures():
    signatures = {c: sorted(_visual_geoms(c)) for c in ITEMS}
    assert len(ITEMS) == 10
    for a, b in itertools.combinations(ITEMS, 2):
        assert signatures[a] != signatures[b], f"{a} and {b} look the same"


def test_items_differ_in_shape_and_palette_not_only_colour():
    """Without colour, no two items match: their body shapes differ (box or cylinder) or
    their bounding boxes differ by more than 5 mm. No two items use the same colours, and
    every item carries a label pattern (two colours or more)."""
    bodies = {c: _visual_geoms(c)[0][0] for c in ITEMS}  # the first geom is the body
    sizes = {c: 2 * object_info(c).build("probe").total_size for c in ITEMS}
    palettes = {c: frozenset(rgba for _, _, rgba in _visual_geoms(c)) for c in ITEMS}
    for c in ITEMS:
        assert len(palettes[c]) >= 2, f"{c} has no label: one colour only"
    for a, b in itertools.combinations(ITEMS, 2):
        assert bodies[a] != bodies[b] or np.abs(sizes[a] - sizes[b]).max() > 0.005, (
            f"{a} {sizes[a]} and {b} {sizes[b]} have the same shape and proportions")
        assert palettes[a] != palettes[b], f"{a} and {b} use the same colours"


@pytest.mark.parametrize("category", ITEMS)
def test_item_fits_between_the_open_fingers(category):
    """Body grasps close across local x; the item's extent there must fit the gripper."""
    info = object_info(category)
    assert info.grasp == "body"
    width = 2 * float(info.build("probe").total_size[0])
    assert width <= MAX_GRASP_WIDTH, f"{category} is {width * 100:.1f} cm across its grasp axis"
    height = 2 * float(info.build("probe").total_size[2])
    assert 0.012 < info.grasp_height < height, f"{category} grasp point off the item"


@pytest.fixture(scope="module")
def soup_env():
    env = TaskSuiteEnv(suite="libero_object", task="pick_up_the_alphabet_soup_and_place_it_in_"
                       "the_basket", obs_mode="proprio")
    env.reset(options={"init_state": 0})
    yield env
    env.close()


def _put(scene, name: str, pos) -> None:
    """Teleport an object (upright, at rest) so its bottom is at ``pos``."""
    half_h = -float(scene.entity(name).model.bottom_offset[2])
    joint = scene.entity(name).model.joints[0]
    scene.sim.data.set_joint_qpos(joint, np.concatenate([np.asarray(pos) + [0, 0, half_h],
                                                         [1.0, 0, 0, 0]]))
    scene.sim.data.set_joint_qvel(joint, np.zeros(6))
    scene.sim.forward()


def test_basket_region_lies_on_the_basket_floor(soup_env):
    scene = soup_env.scene
    frame = scene.region("basket_1_contain_region")
    assert frame.owner == "basket_1"
    basket = scene.body_pos("basket_1")
    bottom = basket[2] + scene.entity("basket_1").model.bottom_offset[2]
    assert np.linalg.norm(frame.pos[:2] - basket[:2]) < 1e-6
    assert 0.0 < frame.pos[2] - bottom < 0.02, "the region should sit on the floor's top"
    assert np.all(frame.half > 0.05), f"region {frame.half} is too small to place an item in"


def test_in_basket_holds_only_when_the_item_rests_inside(soup_env):
    env, scene = soup_env, soup_env.scene
    region = "basket_1_contain_region"
    env.reset(options={"init_state": 0})
    assert not inside(scene, "alphabet_soup_1", region), "In holds at the start"
    floor = scene.region(region).pos
    _put(scene, "alphabet_soup_1", floor + [0, 0, 0.15])  # hovering above the basket
    assert not inside(scene, "alphabet_soup_1", region), "In holds without contact"
    _put(scene, "alphabet_soup_1", floor + [0, 0, 0.002])
    for _ in range(10):
        scene.step(HOLD)
    assert inside(scene, "alphabet_soup_1", region), "In fails for an item on the floor"
    assert scene._check_success()
    beside = floor + [0.2, 0.0, 0.0]  # on the table, clear of the basket and the groceries
    _put(scene, "alphabet_soup_1", [beside[0], beside[1], scene.table_top_z + 0.002])
    for _ in range(10):
        scene.step(HOLD)
    assert not inside(scene, "alphabet_soup_1", region), "In holds for an item beside it"


@pytest.mark.parametrize("index", [3, 7])  # a bottle and a carton
def test_expert_puts_item_in_basket(scripted_episodes, index):
    results = scripted_episodes("libero_object", index, [0, 1])
    failed = [r for r in results if not r.success]
    assert not failed, f"expert failed: {failed}"
    assert all(r.steps < 280 for r in results)
