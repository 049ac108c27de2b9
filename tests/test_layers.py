"""No module of flowvla_bench imports from a layer above its own (docs: DESIGN.md).

Lowest first: top-level helpers (provenance, stats) < sim < envs < experts < data < models
< harness < commands, experiments (the top floor: the CLI's subcommands, ``cli.py``, and the
FlowVLA paper's sweeps and pages). Imports inside functions count too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import flowvla_bench

PACKAGE = Path(flowvla_bench.__file__).parent
LAYERS = ("base", "sim", "envs", "experts", "data", "models", "harness", "commands",
          "experiments")
TOP = ("commands", "experiments")  # one floor: either may import the other


def layer_of(module: str) -> str:
    parts = module.split(".")
    if module == "flowvla_bench.cli":
        return "commands"
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else "base"


def floor(layer: str) -> int:
    return LAYERS.index(TOP[0]) if layer in TOP else LAYERS.index(layer)


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    base = PACKAGE.parent / Path(*name.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def imported_modules(path: Path, module: str):
    """(line, module) for every flowvla_bench module that ``path`` imports."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                source = ".".join(anchor + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            # ``from pkg import sub`` imports the submodule; ``from mod import name``, mod
            names = [f"{source}.{a.name}" if is_module(f"{source}.{a.name}") else source
                     for a in node.names]
        else:
            continue
        for name in dict.fromkeys(names):
            if name.split(".")[0] == "flowvla_bench":
                yield node.lineno, name


def upward_imports() -> list[str]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = module_name(path)
        if module == "flowvla_bench":  # the package entry point: it registers the gym ids
            continue
        own = floor(layer_of(module))
        for line, name in imported_modules(path, module):
            if floor(layer_of(name)) > own:
                found.append(f"{path.relative_to(PACKAGE.parent)}:{line} ({layer_of(module)}) "
                             f"imports {name} ({layer_of(name)})")
    return found


def test_layer_map_puts_cli_modules_on_top_and_helpers_at_the_bottom():
    assert layer_of("flowvla_bench.provenance") == "base"
    assert layer_of("flowvla_bench.commands.flowvla") == "commands"
    assert layer_of("flowvla_bench.experiments.sweeps") == "experiments"
    assert layer_of("flowvla_bench.cli") == "commands"
    assert floor("experiments") == floor("commands") > floor("harness")
    assert layer_of("flowvla_bench.envs.suites") == "envs"


def test_no_module_imports_from_a_layer_above_its_own():
    found = upward_imports()
    assert not found, "upward imports (move the shared code down a layer):\n" + "\n".join(found)
