"""Shared test setup: plots run headless, and tests import the project from the checkout."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

from hypothesis import settings

# CI runs the same examples every time, so a red run can be replayed exactly.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
