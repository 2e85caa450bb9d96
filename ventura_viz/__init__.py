"""ventura-viz: turn robot logs into language-conditioned path-planning datasets (VENTURA)."""

__version__ = "0.1.0"

from ventura_viz.errors import VenturaError

__all__ = ["VenturaError", "__version__"]
