"""Pure math shared by the world and the agents (neither imports the other).

Everything here is deterministic under the numeric contract of ``docs/NUMERICS.md``: scalar
IEEE-754 arithmetic and scalar ``math`` calls only.
"""
