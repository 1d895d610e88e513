"""The three chains of a lift as :class:`~jaxlift.models.chain.Agent` descriptions, read from
their data files (``jaxlift/models/data/``): which joints the NLP moves and which are actuated
is each joint's ``role`` there, not code."""

from __future__ import annotations

from jaxlift.models._template import read_json
from jaxlift.models.chain import Agent, agent_from_dict

HUMAN_ARM: Agent = agent_from_dict(read_json("human_arm.json"), source="human_arm.json")
"""The human: ``global_x`` / ``global_y`` fixed (the feet), ``global_z`` passive (the hip may
sink), the 10 physical joints actuated."""

SAWYER: Agent = agent_from_dict(read_json("sawyer.json"), source="sawyer.json")
"""The robot: the pedestal's three global joints fixed, ``right_j0`` … ``right_j6`` actuated."""

BOX: Agent = agent_from_dict(read_json("box.json"), source="box.json")
"""The box: its six pose DOFs passive."""
