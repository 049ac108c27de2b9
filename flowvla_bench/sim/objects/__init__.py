"""Procedural stand-ins for LIBERO's scanned objects, built from MJCF primitives.

Movable objects are robosuite ``CompositeObject``s with a free joint. Articulated fixtures
(the cabinet, the stove) are MJCF files in ``assets/`` loaded as ``MujocoXMLObject``s.
Every object declares how the expert grasps it (``grasp``) and the named regions it
offers to BDDL (``regions``: site names inside the object, e.g. ``top_side``).

Each family module defines ``CATEGORIES`` (name -> ``ObjectInfo``) and ``ALIASES`` (LIBERO's
category names for our stand-ins); a new family is one module added to ``FAMILIES``.
"""

from __future__ import annotations

from flowvla_bench.sim.objects import fixtures, groceries, household, kitchen, simpler
from flowvla_bench.sim.objects.primitives import ObjectInfo

FAMILIES = (kitchen, fixtures, simpler, groceries, household)
CATEGORIES: dict[str, ObjectInfo] = {k: v for f in FAMILIES for k, v in f.CATEGORIES.items()}
ALIASES: dict[str, str] = {k: v for f in FAMILIES for k, v in f.ALIASES.items()}


def object_info(category: str) -> ObjectInfo:
    """Look up a category (or a LIBERO alias of one); unknown names list the valid ones."""
    key = ALIASES.get(category, category)
    if key not in CATEGORIES:
        known = ", ".join(sorted(set(CATEGORIES) | set(ALIASES)))
        raise ValueError(f"unknown object category {category!r}; known categories: {known}")
    return CATEGORIES[key]


__all__ = ["ALIASES", "CATEGORIES", "ObjectInfo", "object_info"]
