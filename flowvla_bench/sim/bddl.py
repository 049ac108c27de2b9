"""Parser for LIBERO's BDDL task dialect (``(define (problem ...) (:domain ...) ...)``).

Every fact argument and obj_of_interest entry must be a declared object or fixture or a
declared region's full name (``<target>_<region name>``); all LIBERO files satisfy this, so
no looser rule is needed. Region targets are not checked against the declarations: LIBERO's
own libero_goal files declare regions on ``bowl_drainer_1`` without declaring that instance.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field, replace

logger = logging.getLogger(__name__)

PREDICATES: dict[str, int] = {
    "On": 2, "In": 2, "Open": 1, "Close": 1, "TurnOn": 1, "TurnOff": 1, "Up": 1,
}
_CANON = {name.lower(): name for name in PREDICATES}
SECTIONS = (":domain", ":language", ":regions", ":fixtures", ":objects",
            ":obj_of_interest", ":init", ":goal")
_REQUIRED = (":domain", ":language", ":goal")
_REGION_KEYS = (":target", ":ranges", ":yaw_rotation")
_TOKEN = re.compile(r";[^\n]*|\s+|[()]|[^\s();]+")
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


class BDDLError(ValueError):
    """Malformed task file: message is 'FILE:LINE: what was wrong; expected ...'."""

    def __init__(self, message: str, path: str | None = None, line: int | None = None):
        super().__init__(f"{path or '<string>'}:{line if line is not None else '?'}: {message}")
        self.path = path
        self.line = line


@dataclass(frozen=True)
class Region:
    """A named placement region on a target (the table, or a fixture/object)."""

    name: str
    target: str
    ranges: tuple[tuple[float, float, float, float], ...] = ()
    yaw_rotation: tuple[tuple[float, float], ...] = ()

    @property
    def full_name(self) -> str:
        """The name init/goal facts use for this region."""
        return f"{self.target}_{self.name}"


@dataclass(frozen=True)
class Fact:
    """One ground predicate, e.g. ``On(bowl_1, plate_1)``, with its source line."""

    predicate: str
    args: tuple[str, ...]
    line: int


@dataclass(frozen=True)
class TaskSpec:
    """A parsed BDDL task."""

    problem: str
    domain: str
    language: str
    regions: dict[str, Region] = field(hash=False)
    fixtures: dict[str, str] = field(hash=False)
    objects: dict[str, str] = field(hash=False)
    obj_of_interest: tuple[str, ...]
    init: tuple[Fact, ...]
    goal: tuple[Fact, ...]
    path: str | None
    text: str

    def categories(self) -> set[str]:
        """All object and fixture categories."""
        return set(self.objects.values()) | set(self.fixtures.values())


@dataclass(frozen=True)
class _Node:
    """An atom (``atom`` set) or a parenthesised list (``items``), with source position."""

    line: int
    start: int
    end: int
    atom: str | None = None
    items: tuple[_Node, ...] = ()


class _Parser:
    def __init__(self, text: str, path: str | None):
        self.text, self.path = text, path

    def fail(self, line: int | None, message: str) -> BDDLError:
        return BDDLError(message, self.path, line)

    def read(self) -> list[_Node]:
        """Tokenize into a tree. An unclosed '(' is reported where indentation first betrays
        it (a line starting '(' no deeper than the line opening the enclosing list), else as
        the innermost list still open at end of file."""
        stack: list[tuple[int, int, list[_Node], int]] = []  # line, offset, items, indent
        top: list[_Node] = []
        line, line_start, indent, suspect = 1, 0, None, None
        for m in _TOKEN.finditer(self.text):
            tok = m.group()
            if tok.isspace() or tok.startswith(";"):
                if "\n" in tok:
                    line += tok.count("\n")
                    line_start, indent = m.start() + tok.rindex("\n") + 1, None
                continue
            first = indent is None
            if first:
                indent = m.start() - line_start
            if tok == "(":
                if first and stack and suspect is None and indent <= stack[-1][3]:
                    suspect = stack[-1][0]
                stack.append((line, m.start(), [], indent))
            elif tok == ")":
                if not stack:
                    raise self.fail(line, "unbalanced ')' closes nothing; expected a matching '('")
                oline, start, items, _ = stack.pop()
                node = _Node(oline, start, m.end(), None, tuple(items))
                (stack[-1][2] if stack else top).append(node)
            else:
                (stack[-1][2] if stack else top).append(_Node(line, m.start(), m.end(), tok))
        if stack:
            raise self.fail(suspect or stack[-1][0],
                            "unbalanced '(' opened here is never closed; expected a matching ')'")
        return top

    def atom(self, node: _Node, what: str) -> str:
        if node.atom is None:
            raise self.fail(node.line, f"got a parenthesised list; expected {what}")
        return node.atom

    def lst(self, node: _Node, what: str) -> tuple[_Node, ...]:
        if node.atom is not None:
            raise self.fail(node.line, f"got '{node.atom}'; expected {what}")
        return node.items

    def numbers(self, node: _Node, count: int, what: str) -> tuple[float, ...]:
        items = self.lst(node, f"a ({what}) entry")
        if len(items) != count:
            raise self.fail(node.line, f"entry has {len(items)} values; "
                            f"expected {count} numbers ({what})")
        for item in items:
            if not _NUMBER.fullmatch(tok := self.atom(item, "a number")):
                raise self.fail(item.line, f"'{tok}' is not a number; expected a decimal number")
        return tuple(float(self.atom(item, "a number")) for item in items)

    def region(self, node: _Node) -> Region:
        items = self.lst(node, "a region like (name (:target ...) (:ranges ...))")
        name = self.atom(items[0], "a region name") if items else ""
        attrs: dict[str, _Node] = {}
        for attr in items[1:]:
            parts = self.lst(attr, "a region attribute like (:target main_table)")
            key = self.atom(parts[0], "a region attribute keyword").lower() if parts else ""
            if key not in _REGION_KEYS:
                raise self.fail(attr.line, f"unknown region attribute '{key}'; "
                                f"expected one of {', '.join(_REGION_KEYS)}")
            if len(parts) != 2:
                raise self.fail(attr.line, f"{key} takes one value; expected ({key} VALUE)")
            attrs[key] = parts[1]
        if ":target" not in attrs:
            raise self.fail(node.line, f"region '{name}' has no target; expected (:target NAME)")
        ranges = []
        for entry in self.lst(attrs[":ranges"], "a list of ranges") if ":ranges" in attrs else ():
            x0, y0, x1, y1 = self.numbers(entry, 4, "x_min y_min x_max y_max")
            if x0 > x1 or y0 > y1:
                raise self.fail(entry.line, f"range ({x0} {y0} {x1} {y1}) is inverted; "
                                "expected x_min <= x_max and y_min <= y_max")
            ranges.append((x0, y0, x1, y1))
        yaws = self.lst(attrs[":yaw_rotation"], "a list of yaw ranges") if (
            ":yaw_rotation" in attrs) else ()
        yaw = tuple(self.numbers(e, 2, "yaw_min yaw_max") for e in yaws)
        return Region(name, self.atom(attrs[":target"], "a target name"), tuple(ranges), yaw)

    def instances(self, items: tuple[_Node, ...], out: dict[str, str], other: dict) -> None:
        """Parse ``a b - category c - other`` groups into ``out`` (names unique across both)."""
        pending: list[str] = []
        it = iter(items)
        for item in it:
            if (tok := self.atom(item, "an instance name")) != "-":
                if tok in out or tok in other or tok in pending:
                    raise self.fail(item.line, f"'{tok}' declared twice; expected unique names")
                pending.append(tok)
                continue
            cat = next(it, None)
            if not pending or cat is None or cat.atom in (None, "-"):
                raise self.fail(item.line, "misplaced '-'; expected 'name ... - category'")
            out.update(dict.fromkeys(pending, cat.atom))
            pending = []
        if pending:
            raise self.fail(items[-1].line, f"'{pending[0]}' has no category; "
                            "expected 'name ... - category'")

    def fact(self, node: _Node) -> Fact:
        items = self.lst(node, "a fact like (On a b)")
        raw = self.atom(items[0], "a predicate name") if items else ""
        if (pred := _CANON.get(raw.lower())) is None:
            raise self.fail(node.line, f"unknown predicate '{raw}'; "
                            f"expected one of {', '.join(PREDICATES)}")
        args = tuple(self.atom(a, f"an argument name for {pred}") for a in items[1:])
        if len(args) != PREDICATES[pred]:
            raise self.fail(node.line, f"{pred} got {len(args)} arguments; "
                            f"expected {PREDICATES[pred]}")
        return Fact(pred, args, node.line)

    def parse(self) -> TaskSpec:
        top = self.read()
        root = top[0] if top else _Node(1, 0, 0, "")
        items = root.items
        if len(top) != 1 or not items or (items[0].atom or "").lower() != "define":
            raise self.fail(top[1].line if len(top) > 1 else root.line,
                            "expected exactly one (define (problem NAME) ...) form")
        head = self.lst(items[1], "(problem NAME)") if len(items) > 1 else ()
        if len(head) != 2 or (head[0].atom or "").lower() != "problem":
            raise self.fail(root.line, "missing problem name; expected (problem NAME) after define")
        sections: dict[str, _Node] = {}
        for sec in items[2:]:
            parts = self.lst(sec, "a section like (:goal ...)")
            if (key := (parts[0].atom or "").lower() if parts else "") not in SECTIONS:
                raise self.fail(sec.line, f"unknown section '{key}'; "
                                f"expected one of {', '.join(SECTIONS)}")
            if key in sections:
                raise self.fail(sec.line, f"duplicate section {key}; expected it once")
            sections[key] = sec
        for key in _REQUIRED:
            if key not in sections:
                raise self.fail(root.line, f"missing required section ({key} ...); "
                                f"expected sections {', '.join(_REQUIRED)}")

        def body(key: str) -> tuple[_Node, ...]:
            return sections[key].items[1:] if key in sections else ()

        if len(domain := body(":domain")) != 1:
            raise self.fail(sections[":domain"].line, "expected (:domain NAME)")
        if not (words := body(":language")):
            raise self.fail(sections[":language"].line, "empty language; expected instruction")
        language = " ".join(self.text[words[0].start:words[-1].end].split())
        fixtures: dict[str, str] = {}
        objects: dict[str, str] = {}
        self.instances(body(":fixtures"), fixtures, objects)
        self.instances(body(":objects"), objects, fixtures)
        regions: dict[str, Region] = {}
        for node in body(":regions"):
            if (reg := self.region(node)).full_name in regions:
                raise self.fail(node.line, f"region '{reg.full_name}' declared twice; "
                                "expected unique region names per target")
            regions[reg.full_name] = reg
        interest = tuple(self.atom(n, "an instance name") for n in body(":obj_of_interest"))
        init = tuple(self.fact(n) for n in body(":init"))
        goal_nodes = body(":goal")
        g = self.lst(goal_nodes[0], "a goal like (And (On a b))") if len(goal_nodes) == 1 else ()
        members = g[1:] if g and (g[0].atom or "").lower() == "and" else goal_nodes[:1]
        if not g or not members:
            raise self.fail(sections[":goal"].line, "empty or ambiguous goal; expected one "
                            "fact or one (And fact ...) with at least one fact")
        goal = tuple(self.fact(n) for n in members)
        known = fixtures.keys() | objects.keys() | regions.keys()
        refs = [(a, f.line, f.predicate) for f in init + goal for a in f.args]
        refs += [(n, node.line, ":obj_of_interest")
                 for n, node in zip(interest, body(":obj_of_interest"), strict=True)]
        for name, line, where in refs:
            if name not in known:
                raise self.fail(line, f"unknown name '{name}' in {where}; "
                                "expected a declared object, fixture or region")
        return TaskSpec(self.atom(head[1], "a problem name"), self.atom(domain[0], "a domain name"),
                        language, regions, fixtures, objects, interest, init, goal,
                        self.path, self.text)


# LIBERO names each scene's table after its room; the engine has one table, ``main_table``.
TABLE = "main_table"
TABLE_CATEGORIES = {"table", "main_table", "kitchen_table", "living_room_table", "study_table",
                    "coffee_table", "floor"}


def canonical_table(spec: TaskSpec) -> TaskSpec:
    """Rename a LIBERO room table (``kitchen_table - kitchen_table``) to ``main_table - table``,
    with its regions and every fact that names them."""
    tables = [n for n, c in spec.fixtures.items() if c in TABLE_CATEGORIES]
    if tables == [TABLE] and spec.fixtures[TABLE] == "table" or not tables:
        return spec
    if len(tables) > 1:
        raise BDDLError(f"expected one table fixture, got {', '.join(tables)}", spec.path)
    old = tables[0]

    def rename(name: str) -> str:
        if name == old:
            return TABLE
        return TABLE + name[len(old):] if name.startswith(old + "_") else name

    regions = {}
    for reg in spec.regions.values():
        reg = Region(reg.name, rename(reg.target), reg.ranges, reg.yaw_rotation)
        regions[reg.full_name] = reg
    facts = [tuple(Fact(f.predicate, tuple(map(rename, f.args)), f.line) for f in fs)
             for fs in (spec.init, spec.goal)]
    fixtures = {rename(n): ("table" if n == old else c) for n, c in spec.fixtures.items()}
    return replace(spec, regions=regions, fixtures=fixtures, init=facts[0], goal=facts[1],
                   obj_of_interest=tuple(map(rename, spec.obj_of_interest)))


def parse_bddl(text: str, path: str | None = None) -> TaskSpec:
    """Parse BDDL source text; raises BDDLError with 'FILE:LINE:' on malformed input."""
    return _Parser(text, path).parse()


def load_bddl(path: str | os.PathLike) -> TaskSpec:
    """Read and parse a BDDL file."""
    path = os.fspath(path)
    with open(path, encoding="utf-8") as fh:
        spec = parse_bddl(fh.read(), path)
    logger.debug("parsed %s: %d objects, %d goal facts", path, len(spec.objects), len(spec.goal))
    return spec
