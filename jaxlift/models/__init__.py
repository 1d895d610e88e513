"""Multibody models as data: :class:`Chain` and the factories of the three chains of a lift."""

from jaxlift.models.box import box
from jaxlift.models.chain import Chain, chain_from_dict, chain_to_dict, load_chain, make_chain, save_chain
from jaxlift.models.human import human_arm
from jaxlift.models.placement import PAPER_TO_WORLD, placement
from jaxlift.models.sawyer import sawyer

__all__ = [
    "Chain", "make_chain", "load_chain", "save_chain", "chain_from_dict", "chain_to_dict",
    "human_arm", "sawyer", "box", "placement", "PAPER_TO_WORLD",
]
