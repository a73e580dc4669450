"""Contracts shared by the simulator, the autopilot and the ground station.

Everything here is pure: kinematics, vehicle parameters, motor layout, wire encoding. No sockets,
clocks or files except the loader of vehicle presets, which reads the file it is given.
"""
