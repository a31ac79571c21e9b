"""The one lockstep engine: agent runners and the world stepped together, no I/O.

Above ``world`` and ``agents`` (it joins them), below ``replay`` and the process shells (which
drive it). ``engine.agent``: one agent core fed message by message; ``engine.lockstep``: world
and every agent in lockstep, tick group by tick group.
"""
