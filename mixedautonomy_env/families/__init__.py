"""One module per traffic family and their registry.

Each family module owns what is particular to it - the network builder (netconvert input), the
placement of the vehicles at reset, the centralized ``state()`` layout and size, with one call
signature (:class:`StateInputs`), its headline metric and its expert's rule - and exposes it as
``FAMILY`` (see :class:`Family`). The env and the
other modules ask the family object instead of branching on its name. A new family is one new
module here, one geometry dataclass in ``config_networks.py`` and a TOML file in ``configs/families/``
(``sumo_files`` - your own ``.net.xml`` and route file - shows the optional hooks of :class:`Family`).
"""

from __future__ import annotations

from typing import Any

from mixedautonomy_env.families import bottleneck, figure_eight, grid, merge, sumo_files
from mixedautonomy_env.families.base import Family, State, StateInputs
from mixedautonomy_env.networks import BuiltNetwork, NetworkSpec, build_from_spec

FAMILIES: dict[str, Family] = {f.FAMILY.name: f.FAMILY for f in (bottleneck, figure_eight, grid, merge, sumo_files)}

__all__ = ["FAMILIES", "Family", "State", "StateInputs", "build_network", "build_spec", "for_network", "get"]


def get(name: str) -> Family:
    """The family called ``name``."""
    try:
        return FAMILIES[name]
    except KeyError:
        raise ValueError(f"no family {name!r}; families are {', '.join(sorted(FAMILIES))}") from None


def for_network(net: Any) -> Family:
    """The family whose geometry config ``net`` is."""
    for family in FAMILIES.values():
        if isinstance(net, family.network):
            return family
    raise TypeError(f"no network builder for {type(net).__name__}")


def build_spec(net: Any) -> NetworkSpec:
    """The netconvert input of a family's geometry config (its family module builds it)."""
    return for_network(net).build_spec(net)


def build_network(net: Any) -> BuiltNetwork:
    """Build (or fetch from the cache) the ``.net.xml`` of a geometry config: the family's own ``build``
    where it has one (a user network's file copied into the cache), else
    :func:`mixedautonomy_env.networks.build_from_spec` on :func:`build_spec` (netconvert)."""
    family = for_network(net)
    build = getattr(family, "build", None)
    return build(net) if build is not None else build_from_spec(family.build_spec(net), net)
