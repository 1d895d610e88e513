"""Multibody models as data: :class:`Chain`, the factories of the three chains of a lift and their
:class:`Agent` descriptions (joint names and roles)."""

from jaxlift.models.agents import BOX, HUMAN_ARM, SAWYER
from jaxlift.models.box import box
from jaxlift.models.chain import (
    Agent,
    Chain,
    agent_from_dict,
    chain_from_dict,
    chain_to_dict,
    load_chain,
    make_chain,
    save_chain,
)
from jaxlift.models.human import human_arm
from jaxlift.models.placement import PAPER_TO_WORLD, placement
from jaxlift.models.sawyer import sawyer

__all__ = [
    "Chain", "make_chain", "load_chain", "save_chain", "chain_from_dict", "chain_to_dict",
    "human_arm", "sawyer", "box", "placement", "PAPER_TO_WORLD",
    "Agent", "agent_from_dict", "HUMAN_ARM", "SAWYER", "BOX",
]
