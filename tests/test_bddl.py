"""Tests for the LIBERO BDDL parser."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from flowvla_bench.sim.bddl import (
    PREDICATES,
    BDDLError,
    Fact,
    Region,
    TaskSpec,
    load_bddl,
    parse_bddl,
)

LIBERO_DIR = Path("/tmp/libero_dl/libero-0.1.1/libero/libero/bddl_files")

TASK = """\
(define (problem Toy_Kitchen_Task)
  (:domain robosuite)
  (:language  Open the Cupboard,
      then put   the red mug in it)
  (:regions
    (mug_start
      (:target counter)
      (:ranges (
          (-0.1 0.2 0.05 0.3)
          (1e-2 -.5 0.5 -0.25)
        )
      )
      (:yaw_rotation (
          (0.0 1.5707963267948966)
        )
      )
    )
    (shelf_space
      (:target cupboard_1)
    )
  )
  (:fixtures
    counter - table
    cupboard_1 - cupboard
  )
  (:objects
    red_mug_1 blue_mug_1 - mug
    lamp_1 - lamp
  )
  (:obj_of_interest
    red_mug_1
    cupboard_1_shelf_space
  )
  (:init
    (On red_mug_1 counter_mug_start)
    (on blue_mug_1 counter)
    (close cupboard_1)
    (TURNOFF lamp_1)
  )
  (:goal
    (and (Open cupboard_1) (IN red_mug_1 cupboard_1_shelf_space) (turnon lamp_1) (up blue_mug_1))
  )
)
"""


def line_of(text: str, needle: str) -> int:
    """1-based line of the first occurrence of needle in text."""
    assert needle in text, needle
    return text[: text.index(needle)].count("\n") + 1


def broken(old: str, new: str) -> str:
    """TASK with one (unique) substring replaced."""
    assert TASK.count(old) == 1, old
    return TASK.replace(old, new)


def expect_error(text: str, line: int, *words: str) -> BDDLError:
    with pytest.raises(BDDLError) as info:
        parse_bddl(text)
    err = info.value
    msg = str(err)
    assert msg.startswith(f"<string>:{line}: "), msg
    assert err.line == line and err.path is None
    for word in words:
        assert word in msg, (word, msg)
    return err


def test_parses_every_field() -> None:
    spec = parse_bddl(TASK)
    assert isinstance(spec, TaskSpec)
    assert spec.problem == "Toy_Kitchen_Task"
    assert spec.domain == "robosuite"
    assert spec.language == "Open the Cupboard, then put the red mug in it"
    assert spec.fixtures == {"counter": "table", "cupboard_1": "cupboard"}
    assert spec.objects == {"red_mug_1": "mug", "blue_mug_1": "mug", "lamp_1": "lamp"}
    assert spec.categories() == {"table", "cupboard", "mug", "lamp"}
    assert spec.obj_of_interest == ("red_mug_1", "cupboard_1_shelf_space")
    assert spec.regions == {
        "counter_mug_start": Region(
            "mug_start", "counter",
            ((-0.1, 0.2, 0.05, 0.3), (0.01, -0.5, 0.5, -0.25)),
            ((0.0, 1.5707963267948966),),
        ),
        "cupboard_1_shelf_space": Region("shelf_space", "cupboard_1", (), ()),
    }
    assert spec.regions["cupboard_1_shelf_space"].full_name == "cupboard_1_shelf_space"
    init_line = line_of(TASK, "(On red_mug_1")
    assert spec.init == (
        Fact("On", ("red_mug_1", "counter_mug_start"), init_line),
        Fact("On", ("blue_mug_1", "counter"), init_line + 1),
        Fact("Close", ("cupboard_1",), init_line + 2),
        Fact("TurnOff", ("lamp_1",), init_line + 3),
    )
    goal_line = line_of(TASK, "(and (Open")
    assert spec.goal == (
        Fact("Open", ("cupboard_1",), goal_line),
        Fact("In", ("red_mug_1", "cupboard_1_shelf_space"), goal_line),
        Fact("TurnOn", ("lamp_1",), goal_line),
        Fact("Up", ("blue_mug_1",), goal_line),
    )
    assert spec.path is None and spec.text == TASK
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.problem = "x"  # type: ignore[misc]


def test_yaw_rotation_and_missing_ranges() -> None:
    spec = parse_bddl(TASK)
    start = spec.regions["counter_mug_start"]
    assert start.yaw_rotation == ((0.0, 1.5707963267948966),)
    assert len(start.ranges) == 2 and all(len(r) == 4 for r in start.ranges)
    shelf = spec.regions["cupboard_1_shelf_space"]
    assert shelf.ranges == () and shelf.yaw_rotation == ()


def test_predicates_case_insensitive_and_canonical() -> None:
    spec = parse_bddl(TASK)
    used = {f.predicate for f in spec.init + spec.goal}
    assert used == set(PREDICATES)
    assert PREDICATES == {"On": 2, "In": 2, "Open": 1, "Close": 1, "TurnOn": 1, "TurnOff": 1,
                          "Up": 1}
    text = broken("(TURNOFF lamp_1)", "(tUrNoFf lamp_1)")
    assert parse_bddl(text).init[-1].predicate == "TurnOff"


def test_single_fact_goal_is_one_tuple() -> None:
    text = broken("(and (Open cupboard_1) (IN red_mug_1 cupboard_1_shelf_space) "
                  "(turnon lamp_1) (up blue_mug_1))", "(open cupboard_1)")
    assert parse_bddl(text).goal == (Fact("Open", ("cupboard_1",), line_of(text, "(open c")),)


def test_load_bddl_records_path(tmp_path: Path) -> None:
    good = tmp_path / "toy.bddl"
    good.write_text(TASK)
    assert load_bddl(good).path == str(good)
    bad = tmp_path / "bad.bddl"
    bad.write_text(broken("(:language", "(:lang"))
    with pytest.raises(BDDLError) as info:
        load_bddl(bad)
    assert str(info.value).startswith(f"{bad}:3: ")
    assert info.value.path == str(bad) and isinstance(info.value, ValueError)


def test_unclosed_paren_reports_where_it_opened() -> None:
    text = broken("(close cupboard_1)", "(close cupboard_1")
    expect_error(text, line_of(text, "(close"), "unbalanced", "'('", "opened")


def test_extra_close_paren() -> None:
    text = TASK + ")\n"
    expect_error(text, text.count("\n"), "unbalanced", "')'")


@pytest.mark.parametrize("section", [":language", ":goal", ":domain"])
def test_missing_required_section(section: str) -> None:
    start = TASK.index(f"({section}")
    depth, end = 0, start
    for end in range(start, len(TASK)):
        depth += {"(": 1, ")": -1}.get(TASK[end], 0)
        if depth == 0:
            break
    text = TASK[:start] + TASK[end + 1:]
    expect_error(text, 1, "missing", section)


def test_objects_may_be_empty() -> None:
    text = """(define (problem p) (:domain d) (:language go)
      (:fixtures table_1 - table)
      (:objects)
      (:goal (And (Up table_1))))"""
    spec = parse_bddl(text)
    assert spec.objects == {} and spec.regions == {} and spec.init == ()


def test_ranges_entry_needs_four_numbers() -> None:
    text = broken("(-0.1 0.2 0.05 0.3)", "(-0.1 0.2 0.05)")
    expect_error(text, line_of(text, "(-0.1 0.2 0.05)"), "4 numbers", "x_min")


def test_non_number() -> None:
    text = broken("(0.0 1.5707963267948966)", "(0.0 half_pi)")
    expect_error(text, line_of(text, "half_pi"), "'half_pi'", "number")


@pytest.mark.parametrize("entry", ["(0.1 0.2 0.05 0.3)", "(-0.1 0.4 0.05 0.3)"])
def test_inverted_ranges(entry: str) -> None:
    text = broken("(-0.1 0.2 0.05 0.3)", entry)
    expect_error(text, line_of(text, entry), "inverted", "x_min <= x_max")


def test_unknown_section_lists_valid_ones() -> None:
    text = broken("(:obj_of_interest", "(:objects_of_interest")
    expect_error(text, line_of(text, "(:objects_of_interest"), ":objects_of_interest",
                 ":obj_of_interest", ":goal")


def test_unknown_predicate_lists_valid_ones() -> None:
    text = broken("(close cupboard_1)", "(Shut cupboard_1)")
    expect_error(text, line_of(text, "(Shut"), "'Shut'", "On, In, Open, Close, TurnOn")


def test_wrong_arity() -> None:
    text = broken("(on blue_mug_1 counter)", "(on blue_mug_1)")
    expect_error(text, line_of(text, "(on blue_mug_1)"), "On", "1 arguments", "expected 2")


def test_unknown_name_in_fact() -> None:
    text = broken("(turnon lamp_1)", "(turnon lamp_2)")
    expect_error(text, line_of(text, "(turnon lamp_2)"), "'lamp_2'", "declared")


def test_undeclared_region_name_rejected() -> None:
    text = broken("(On red_mug_1 counter_mug_start)", "(On red_mug_1 counter_mug_end)")
    expect_error(text, line_of(text, "counter_mug_end"), "'counter_mug_end'", "region")


@pytest.mark.parametrize(
    ("old", "new", "word"),
    [
        ("lamp_1 - lamp", "lamp_1 -", "category"),
        ("lamp_1 - lamp", "lamp_1 lamp", "category"),
        ("lamp_1 - lamp", "lamp_1 - lamp red_mug_1 - cup", "twice"),
        ("lamp_1 - lamp", "counter - lamp", "twice"),
    ],
)
def test_bad_instance_lists(old: str, new: str, word: str) -> None:
    expect_error(broken(old, new), line_of(TASK, old), word)


def test_not_a_define_form() -> None:
    expect_error("(problem x)", 1, "define")
    expect_error("", 1, "define")


@pytest.mark.skipif(not LIBERO_DIR.is_dir(), reason="LIBERO bddl files not downloaded")
def test_all_libero_files_parse() -> None:
    files = sorted(LIBERO_DIR.rglob("*.bddl"))
    assert files
    specs = [load_bddl(f) for f in files]
    for spec in specs:
        assert spec.language and spec.goal and spec.objects
        assert all(f.predicate in PREDICATES for f in spec.init + spec.goal)
        assert all(name == r.full_name for name, r in spec.regions.items())
    suites = {f.parent.name for f in files}
    print(f"parsed {len(specs)} LIBERO BDDL files from {len(suites)} suites: {sorted(suites)}")
    assert any(r.yaw_rotation for s in specs for r in s.regions.values())
    assert any(len(s.goal) > 1 for s in specs)


def test_unclosed_paren_without_indentation_hint() -> None:
    text = "(define (problem x) (:domain d) (:language go)\n  (:goal (And\n    (Up a)\n"
    expect_error(text, 2, "unbalanced", "'('")  # innermost still open: (And on line 2


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ("(:domain robosuite)", "(:domain robosuite) (:domain other)", ("duplicate", ":domain")),
        ("(:target cupboard_1)", "(:target cupboard_1) (:colour red)", ("':colour'", ":ranges")),
        ("(shelf_space\n      (:target cupboard_1)", "(shelf_space", ("shelf_space", "target")),
        ("    cupboard_1_shelf_space\n", "    cupboard_2\n", ("'cupboard_2'", "obj_of_interest")),
        ("(0.0 1.5707963267948966)", "(0.0 inf)", ("'inf'", "number")),
    ],
)
def test_other_errors(old: str, new: str, words: tuple[str, ...]) -> None:
    expect_error(broken(old, new), line_of(TASK, old.strip() or old), *words)


def test_empty_and_goal_and_trailing_form() -> None:
    text = broken("(and (Open cupboard_1) (IN red_mug_1 cupboard_1_shelf_space) "
                  "(turnon lamp_1) (up blue_mug_1))", "(And)")
    expect_error(text, line_of(text, "(:goal"), "goal", "at least one fact")
    expect_error(TASK + "(define (problem again))\n", TASK.count("\n") + 1, "exactly one")
