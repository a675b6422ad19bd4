"""Phalanx: fully distributed multi-robot formation control with online sensor self-calibration."""

__version__ = "0.1.0"
