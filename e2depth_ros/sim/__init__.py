"""Synthetic DENSE-like event data with exact depth: procedural scenes, ray caster, ESIM model, writers.

Data flows scene -> render -> esim -> shards / bag; ``generate.simulate_sequence``
ties one sequence together and ``cli`` is ``e2depth simulate``.
"""

from e2depth_ros.sim.generate import SequenceSpec, SimulatedSequence, simulate_sequence
from e2depth_ros.sim.shards import Sequence, iter_sequences, load_sequence

__all__ = ["Sequence", "SequenceSpec", "SimulatedSequence", "iter_sequences", "load_sequence", "simulate_sequence"]
