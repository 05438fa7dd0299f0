"""Offline reprocessing of recorded bags and the session report."""
