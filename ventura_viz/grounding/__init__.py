"""Grounding policy `pi_gnd`: path mask + image -> 8 waypoints (paper III-B).

Names are imported on first use, so importing a submodule does not load torch.
"""

__all__ = ["GroundingConfig", "GroundingPolicy"]


def __getattr__(name: str):
    if name in __all__:
        from ventura_viz.grounding import model

        return getattr(model, name)
    raise AttributeError(name)
