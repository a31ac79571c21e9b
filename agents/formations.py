"""Moved to ``fleetmath.formations`` (world, agents and the scenario checks share it); this name
stays for code written against it (import from fleetmath.formations)."""

from fleetmath.formations import *  # noqa: F403
from fleetmath.formations import FORMATIONS, current_offsets, governor_slots, ramp_fraction, slot_motion, slot_offsets

__all__ = ["FORMATIONS", "current_offsets", "governor_slots", "ramp_fraction", "slot_motion", "slot_offsets"]
