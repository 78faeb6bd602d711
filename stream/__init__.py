"""Transports (OSC, MQTT), the wire format, per-performer online sessions and the service.

Imports ``engine`` only; never ``replay``.
"""
