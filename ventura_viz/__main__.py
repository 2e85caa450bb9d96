"""`python -m ventura_viz` is the `ventura-viz` command."""

import sys

from ventura_viz.commands import main

sys.exit(main())
