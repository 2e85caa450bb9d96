"""Sample world: procedural outdoor navigation episodes in MuJoCo with exact ground truth."""

from ventura_viz.sim.episode import EpisodeConfig, generate_episode

__all__ = ["EpisodeConfig", "generate_episode"]
