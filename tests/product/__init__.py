"""Tests of the whole product: the thesis's findings, the docs' code, reproducibility, static
typing, an independent peer."""
