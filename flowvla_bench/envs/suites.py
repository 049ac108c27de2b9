"""Task suites: which BDDL files make a suite, its gym id, its step limit and no-op wait."""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

INIT_STATES_PER_TASK = 50
NOOP_WAIT_STEPS = 10  # no-op steps after reset, not counted toward the step limit
NOOP_ACTION = np.array([0, 0, 0, 0, 0, 0, -1.0])  # zero motion, gripper open
FOLDER_SUITE_STEPS = 600  # step limit of a folder of BDDL files (``folder_suite``)
# LIBERO's suite folders: openpi's LIBERO evaluation gives each suite these step limits
LIBERO_STEP_LIMITS = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300,
                      "libero_10": 520, "libero_90": 400}


def tasks_root() -> Path:
    """The ``tasks/`` folder, shipped inside the wheel as ``flowvla_bench.tasks``."""
    return Path(str(resources.files("flowvla_bench.tasks")))


@dataclass(frozen=True)
class Suite:
    name: str  # e.g. "libero_spatial", the folder under tasks/
    id_stem: str  # e.g. "LiberoSpatial", as in FlowVLA/LiberoSpatial-v0
    max_episode_steps: int
    init_states_per_task: int = INIT_STATES_PER_TASK  # fixed episodes per task
    # Fixed episodes from the task's grid regions (sim/episode_grid.py), not random sampling.
    episode_grid: bool = False
    # SimplerEnv's protocol: no termination on success; success is read at the final step and
    # means the source object is on the target and touches only the target or the robot.
    success_at_final_step: bool = False
    contact_exempt: tuple[str, ...] = ()  # source categories exempt from that contact rule
    # A suite of loose BDDL files (e.g. LIBERO's own) instead of a folder under tasks/; their
    # fixed initial states are generated on first use and cached (``bddl_file_suite``).
    files: tuple[str, ...] = ()
    noop_wait_steps: int = NOOP_WAIT_STEPS  # settle steps after each reset (LIBERO's protocol)

    @property
    def env_id(self) -> str:
        return f"FlowVLA/{self.id_stem}-v0"

    def step_limit(self) -> int:
        """The step limit: the registered env spec's, else ``max_episode_steps``."""
        import gymnasium as gym

        if self.files:  # loose files share one env id; the suite's own limit holds
            return self.max_episode_steps
        spec = gym.spec(self.env_id) if self.env_id in gym.registry else None
        return int((spec and spec.max_episode_steps) or self.max_episode_steps)

    @cached_property
    def task_files(self) -> list[Path]:
        if self.files:
            return [Path(f) for f in self.files]
        return sorted((tasks_root() / self.name).glob("*.bddl"))

    @cached_property
    def task_names(self) -> list[str]:
        """Task names are file stems without the ``Tnn_`` ordering prefix."""
        return [re.sub(r"^T\d+_", "", f.stem) for f in self.task_files]

    def task_index(self, task: int | str) -> int:
        """Resolve a task given by index or name; errors list what is valid."""
        n = len(self.task_files)
        if isinstance(task, (int,)) and not isinstance(task, bool):
            if not 0 <= task < n:
                raise ValueError(
                    f"task index {task} out of range for {self.name}: valid 0..{n - 1}")
            return task
        if isinstance(task, str) and task in self.task_names:
            return self.task_names.index(task)
        valid = "\n  ".join(f"{i}: {t}" for i, t in enumerate(self.task_names))
        raise ValueError(f"unknown task {task!r} in suite {self.name}; valid tasks:\n  {valid}")

    def task_list(self, arg: str | None) -> list[int]:
        """A ``--tasks`` value (comma-separated indices or names; None: every task) as
        indices."""
        if arg is None:
            return list(range(len(self.task_files)))
        return [self.task_index(int(t) if t.strip().isdigit() else t.strip())
                for t in arg.split(",")]

    def init_states_file(self, index: int) -> Path:
        if self.files:  # never write beside a user's file: a cache keyed by the file's text,
            # the placement rule that made the states and how many states it holds
            from flowvla_bench.sim.scene import FIXED_YAW  # robosuite: only when needed

            text = self.task_files[index].read_bytes() + repr(FIXED_YAW).encode()
            digest = hashlib.sha1(text).hexdigest()[:16]
            name = f"{self.task_files[index].stem}-{digest}-{self.init_states_per_task}.npz"
            return cache_dir() / "init_states" / name
        return self.task_files[index].with_suffix(".init.npz")

    def init_states_fix(self, index: int) -> str:
        """How to remake a task's states, as a command that works when pasted."""
        if self.files:  # a cache: remade on the next gym.make once the file is gone
            return f"remove it (rm {self.init_states_file(index)}) and make the env again"
        return f"regenerate with: flowvla-bench init-states --suite {self.name} --tasks {index}"

    def init_states_digest(self, tasks: list[int] | None = None) -> str | None:
        """A hash of every task's stored initial states and of the task and layout each was
        made for (the file's ``digest``: a fixture's pose is in the model, not in the state
        vector), None if some are not made yet: run records carry it, so runs on other
        states are never counted together. ``tasks``: only those (a folder of BDDL files,
        whose states are made per task on first use)."""
        h = hashlib.sha256()
        for index in range(len(self.task_files)) if tasks is None else tasks:
            path = self.init_states_file(index)
            if not path.exists():
                return None
            with np.load(path, allow_pickle=False) as f:
                h.update(np.ascontiguousarray(f["states"]).tobytes())
                h.update(str(f["digest"]).encode())
        return h.hexdigest()[:16]


SUITES: dict[str, Suite] = {
    s.name: s
    for s in (
        Suite("libero_spatial", "LiberoSpatial", 220),
        Suite("libero_object", "LiberoObject", 280),
        Suite("libero_goal", "LiberoGoal", 300),
        Suite("libero_long", "LiberoLong", 520),
        # SimplerEnv's WidowX tasks, 24 grid episodes each. SimplerEnv gives 60 steps at 5 Hz
        # (12 s; the eggplant 120, 24 s). Ours are at 20 Hz: 240 steps is the same 12 s, and
        # the eggplant gets 320 (16 s). The scripted expert (git d90df43) is done, retreat
        # included, by step 146 at the latest, so 120/160 would leave it no margin.
        *(Suite(name, stem, steps, init_states_per_task=24, episode_grid=True,
                success_at_final_step=True, contact_exempt=exempt)
          for name, stem, steps, exempt in (
              ("simpler_spoon_on_towel", "SimplerSpoonOnTowel", 240, ("spoon",)),
              ("simpler_carrot_on_plate", "SimplerCarrotOnPlate", 240, ()),
              ("simpler_stack_block", "SimplerStackBlock", 240, ()),
              ("simpler_eggplant_in_basket", "SimplerEggplantInBasket", 320, ()))),
    )
}


def cache_dir() -> Path:
    """Where generated files for loose BDDL tasks go (``$FLOWVLA_CACHE``, else ~/.cache)."""
    return Path(os.environ.get("FLOWVLA_CACHE", Path.home() / ".cache" / "flowvla-bench"))


def bddl_file_suite(path: str | os.PathLike, max_episode_steps: int = 600,
                    init_states: int = INIT_STATES_PER_TASK) -> Suite:
    """A one-task suite over any BDDL file, e.g. one of LIBERO's published tasks."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"bddl_file {str(path)!r} does not exist; expected a .bddl task file")
    return Suite(f"bddl:{path.stem}", "FromBDDL", max_episode_steps,
                 init_states_per_task=init_states, files=(str(path.resolve()),))


def folder_suite(path: str | os.PathLike, init_states: int = INIT_STATES_PER_TASK) -> Suite:
    """A suite over a folder of BDDL files (each one task, in name order), e.g. one of
    LIBERO's ``bddl_files/libero_spatial``. Its name, ``bddl:<absolute path>@<states>``, is
    what ``get_suite`` takes back (worker processes rebuild it from the name). A LIBERO
    folder name gets that suite's step limit (openpi's LIBERO evaluation), others 600."""
    folder = Path(path).resolve()
    files = sorted(folder.glob("*.bddl")) if folder.is_dir() else []
    if not files:
        raise ValueError(f"{str(path)!r} is not a folder of .bddl task files; a suite is one "
                         f"of {', '.join(SUITES)}, or such a folder")
    if init_states < 1:
        raise ValueError(f"a BDDL folder suite needs >= 1 initial state, got {init_states}")
    return Suite(f"bddl:{folder}@{init_states}", "BDDLSuite",
                 LIBERO_STEP_LIMITS.get(folder.name, FOLDER_SUITE_STEPS),
                 init_states_per_task=init_states, files=tuple(map(str, files)))


def file_stem(name: str) -> str:
    """A suite's name as it goes into file names: a folder suite's is ``bddl-<folder>@<n>``."""
    if not name.startswith("bddl:"):
        return name
    path, states = folder_and_states(name)
    return f"bddl-{Path(path).name}" + (f"@{states}" if states else "")


def folder_and_states(name: str) -> tuple[str, str]:
    """``[bddl:]<path>[@<states>]`` as (path, states), states "" when not given."""
    path, _, states = name.removeprefix("bddl:").partition("@")
    return path, states


def get_suite(name: str) -> Suite:
    """A suite by name: one of ``SUITES``, or a folder of BDDL files (``folder_suite``),
    given as its path or as ``bddl:<path>[@<states>]``."""
    if name not in SUITES:
        path, states = folder_and_states(name)
        if name.startswith("bddl:") or Path(path).is_dir():
            if states and not states.isdigit():
                raise ValueError(f"suite {name!r}: the part after '@' is the number of "
                                 f"initial states per task, got {states!r}")
            return folder_suite(path, int(states) if states else INIT_STATES_PER_TASK)
        raise ValueError(f"unknown suite {name!r}; valid suites: {', '.join(SUITES)}, or a "
                         f"folder of .bddl task files")
    suite = SUITES[name]
    if not suite.task_files:
        raise ValueError(f"suite {name!r} has no task files in {tasks_root() / name}")
    return suite
