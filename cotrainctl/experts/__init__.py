"""Demonstration generators: the ``planner`` (sim data) and the ``teleop`` operator model."""

from cotrainctl.experts.generate import EXPERTS, generate_episode, make_expert, run_expert
from cotrainctl.experts.planner import PlannerExpert, PlannerSettings
from cotrainctl.experts.teleop import OperatorSettings, TeleopExpert

__all__ = [
    "EXPERTS",
    "OperatorSettings",
    "PlannerExpert",
    "PlannerSettings",
    "TeleopExpert",
    "generate_episode",
    "make_expert",
    "run_expert",
]
