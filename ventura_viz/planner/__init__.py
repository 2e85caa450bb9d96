"""Planner `pi_plan`: image diffusion that draws a path mask for an instruction (paper III-A).

Names are imported on first use, so importing a submodule (or the command line) does not load
torch.
"""

__all__ = ["PathPlanPipeline", "PlanOutput"]


def __getattr__(name: str):
    if name in __all__:
        from ventura_viz.planner import pipeline

        return getattr(pipeline, name)
    raise AttributeError(name)
