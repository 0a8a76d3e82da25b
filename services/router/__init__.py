"""Zenoh router: the meeting point of every service on one machine or network.

There is no ``zenohd`` on PyPI, so this is a Zenoh session in router mode. It listens on
``PADLAND_ROUTER_LISTEN`` (default ``tcp/127.0.0.1:7447``, where every service connects by
default) and declares the liveliness token ``padland/<vehicle>/router/alive`` once listening.

Reads: nothing. Writes: nothing (it routes).
Settings (env ``PADLAND_ROUTER_``): ``listen`` (list of endpoints).
"""
