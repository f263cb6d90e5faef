"""sitl: an ArduCopter-like 6-DOF quadrotor simulator that speaks MAVLink over UDP.

It may import mavguide's core and file loaders; mavguide never imports sitl.
"""
