"""Shared test setup: plots run headless, and tests import the project from the checkout."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
