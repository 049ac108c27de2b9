"""Subcommand flags generated from the config dataclasses, so that each option is written
once: its type, default and help are the field's (the help is the comment on the field).

simple-parsing generates them because it is argparse underneath: ``add_arguments(Config,
dest)`` works on each subparser of the existing ``flowvla-bench SUBCOMMAND`` tree, beside
the few plain flags that are not config fields, whereas tyro and draccus each want to own
the whole command line.

A dataclass steers its flags with plain field metadata, so the layers below need no import
of the library: ``choices``, ``alias`` (another flag name), and ``cmd: False`` for a field
that is not a flag of its own, which the command fills in (a path whose default follows from
other flags, the agent spec built from ``--agent``, ...).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib

import simple_parsing
from simple_parsing.help_formatter import SimpleHelpFormatter
from simple_parsing.wrappers import DataclassWrapper


class HelpFormatter(SimpleHelpFormatter):
    """simple-parsing's help (each option's type and default), without a default of None or
    "", and with a plain flag's value named as argparse names it (``--suite SUITE``)."""

    def _get_default_metavar_for_optional(self, action: argparse.Action) -> str:
        if action.type is None:
            return action.dest.upper()
        return super()._get_default_metavar_for_optional(action)

    def _get_default_metavar_for_positional(self, action: argparse.Action) -> str:
        if action.type is None:
            return action.dest
        return super()._get_default_metavar_for_positional(action)

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default in (None, ""):
            return action.help
        return super()._get_help_string(action)


class _LeftToCommand(DataclassWrapper):
    """Builds the dataclass with None in each field that has no flag (``cmd: False``) and no
    default, for the command to fill in."""

    def __init__(self, dataclass: type, *args, **kwargs):
        super().__init__(dataclass, *args, **kwargs)
        left = {f.name: None for f in dataclasses.fields(dataclass)
                if f.metadata.get("cmd") is False and f.default is dataclasses.MISSING
                and f.default_factory is dataclasses.MISSING}
        self.dataclass_fn = functools.partial(dataclass, **left)


class ArgumentParser(simple_parsing.ArgumentParser):
    """The CLI's parser, and its subcommands' (argparse makes them of the same class): flags
    spelled ``--like-this`` for a field ``like_this``, and config dataclasses added by name."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, add_option_string_dash_variants=simple_parsing.DashVariant.DASH,
                         formatter_class=HelpFormatter, **kwargs)
        self._configs: list[tuple[type | str, str]] = []

    def add_config(self, config: type | str, dest: str) -> None:
        """A flag for each field of the dataclass ``config``; the parsed instance is
        ``args.<dest>``. Given as ``"module:Class"``, the class is imported only when this
        parser parses or shows its help (the trainers' modules import torch, which takes
        seconds). Fields left to the command (``cmd: False``) that have no default are None
        in the instance until the command fills them in."""
        self._configs.append((config, dest))

    def _add_configs(self) -> None:
        for config, dest in self._configs:
            if isinstance(config, str):
                module, name = config.split(":")
                config = getattr(importlib.import_module(module), name)
            self.add_arguments(config, dest=dest, dataclass_wrapper_class=_LeftToCommand)
        self._configs = []

    def parse_known_args(self, args=None, namespace=None, attempt_to_reorder=False):
        self._add_configs()
        return super().parse_known_args(args, namespace, attempt_to_reorder)

    def print_help(self, file=None, args=None):
        self._add_configs()
        return super().print_help(file, args)


def given(overrides) -> dict:
    """The fields of a dataclass of optional overrides that a flag set (None: not given)."""
    return {k: v for k, v in dataclasses.asdict(overrides).items() if v is not None}
