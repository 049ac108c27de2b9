"""Articulated fixtures: MJCF files in ``sim/assets`` with slide and hinge joints."""

from __future__ import annotations

from flowvla_bench.sim.objects.primitives import ObjectInfo, xml_fixture

CATEGORIES = {
    "wooden_cabinet": ObjectInfo(
        xml_fixture("wooden_cabinet"), fixture=True,
        regions=("top_side", "top_region", "middle_region", "bottom_region"),
        joints={"top_region": "top_drawer", "middle_region": "middle_drawer",
                "bottom_region": "bottom_drawer"},
        handles={"top_drawer": "top_handle", "middle_drawer": "middle_handle",
                 "bottom_drawer": "bottom_handle"},
    ),
    "flat_stove": ObjectInfo(xml_fixture("flat_stove"), fixture=True, regions=("cook_region",),
                             joints={"cook_region": "knob"}),
    "wine_rack": ObjectInfo(xml_fixture("wine_rack"), fixture=True, regions=("top_region",)),
    "microwave": ObjectInfo(xml_fixture("microwave"), fixture=True, regions=("heating_region",),
                            joints={"heating_region": "door"}, doors=("door",)),
}
ALIASES: dict[str, str] = {}
