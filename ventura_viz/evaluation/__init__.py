"""Evaluation: open loop on an export (`open_loop`), the instruction-following probe on the
sample world (`probe`)."""
