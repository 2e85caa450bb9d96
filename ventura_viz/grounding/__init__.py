"""Grounding policy `pi_gnd`: path mask + image -> 8 waypoints (paper III-B)."""

from ventura_viz.grounding.model import GroundingConfig, GroundingPolicy

__all__ = ["GroundingConfig", "GroundingPolicy"]
