"""Autonomous controller and headless stand-in for the Udacity Search and Sample Return rover simulator."""

__version__ = "0.1.0"
