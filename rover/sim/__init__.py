"""The headless stand-in for the Unity simulator: world, rover dynamics, camera, wire dialect, missions.

It speaks to the controller only over the simulator's socket (or, in process, through the same
telemetry and command codec), and the controller never imports it.
"""
