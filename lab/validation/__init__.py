"""Validation against the shared real recordings (``make validate``)."""
