"""Seeds: every random stream derives from (experiment seed, case, realisation, stream).

A realisation's numbers never depend on which batch, chunk, worker or thread produced it:
each stream is a :class:`numpy.random.SeedSequence` keyed by the full tuple, and a torch
generator is seeded from that sequence only.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from ._torch import torch

__all__ = ["STREAMS", "seed_sequence", "torch_generator", "numpy_generator", "realisation_keys"]

#: Named streams; their integer ids are part of the seed key, so never renumber them.
STREAMS = {"screen": 0, "noise": 1, "wind": 2, "probe": 3, "predictor": 4, "direction": 5,
           "seeing": 6, "boiling": 7}


def seed_sequence(seed: int, *key: int, stream: str) -> np.random.SeedSequence:
    """The SeedSequence of ``stream`` for ``(seed, *key)``, e.g. ``(seed, case, realisation)``."""
    if stream not in STREAMS:
        raise ValueError(f"stream: expected one of {', '.join(STREAMS)}, got {stream!r}")
    return np.random.SeedSequence(entropy=int(seed), spawn_key=(*map(int, key), STREAMS[stream]))


def numpy_generator(seed: int, *key: int, stream: str) -> np.random.Generator:
    """A numpy Generator (PCG64) for one stream of one realisation."""
    return np.random.Generator(np.random.PCG64(seed_sequence(seed, *key, stream=stream)))


def torch_generator(seed: int, *key: int, stream: str, device="cpu") -> torch.Generator:
    """A torch Generator for one stream of one realisation (seeded from its SeedSequence)."""
    state = seed_sequence(seed, *key, stream=stream).generate_state(2, dtype=np.uint32)
    g = torch.Generator(device=device)
    g.manual_seed(int(state[0]) << 32 | int(state[1]) & 0x7FFF_FFFF_FFFF_FFFF)
    return g


def realisation_keys(seed, realisations: int) -> list:
    """Normalise a seed argument to one key tuple per realisation.

    ``seed`` is an int (realisation r gets key ``(seed, r)``) or a sequence of R key tuples
    ``(seed, case, realisation)`` as the ensemble runner passes them.
    """
    if isinstance(seed, (int, np.integer)):
        return [(int(seed), r) for r in range(realisations)]
    keys = [tuple(int(k) for k in (s if isinstance(s, Sequence) else (s,))) for s in seed]
    if len(keys) != realisations:
        raise ValueError(f"seed: expected {realisations} realisation keys, got {len(keys)}")
    return keys
