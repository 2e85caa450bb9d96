"""Batch jobs over a workspace: auto-labelling recordings (one machine's processes)."""
