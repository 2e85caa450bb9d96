"""Sample world: procedural outdoor navigation episodes in MuJoCo with exact ground truth.

Names are imported on first use, so importing a submodule does not load MuJoCo.
"""

__all__ = ["EpisodeConfig", "generate_episode"]


def __getattr__(name: str):
    if name in __all__:
        from ventura_viz.sim import episode

        return getattr(episode, name)
    raise AttributeError(name)
