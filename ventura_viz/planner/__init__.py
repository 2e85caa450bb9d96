"""Planner `pi_plan`: image diffusion that draws a path mask for an instruction (paper III-A)."""

from ventura_viz.planner.pipeline import PathPlanPipeline, PlanOutput

__all__ = ["PathPlanPipeline", "PlanOutput"]
