"""Detector -> model -> features, the parameter catalogue, and the fits ahead in worker processes."""
