"""BVH files played as live streams over the wire (OSC, MQTT), and the demo.

Imports ``stream`` and ``engine``; the command line above it is :mod:`mocaprec.cli`.
"""
