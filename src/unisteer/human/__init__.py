"""Intervention sources: who may take over from the policy at chunk boundaries."""

from unisteer.human.base import Decision, InterventionSource
from unisteer.human.simulated import SimulatedHuman, SimulatedHumanConfig, chunk_deviation

__all__ = ["Decision", "InterventionSource", "SimulatedHuman", "SimulatedHumanConfig", "chunk_deviation"]
