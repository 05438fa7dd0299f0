"""Readers of the shared research data sets."""
