"""Where randomness comes from: seeds derived from integers, and scoped seeding of torch's global generator.

Everything that can take a generator takes one (``numpy.random.Generator`` for data, ``torch.Generator``
for latent noise), created from the run's seed by its owner. Two things cannot: parameter
initialisation and dropout draw from torch's *global* generator. They run inside
:func:`torch_global_seed`, which seeds it for the block and restores its previous state afterwards,
so no code leaves the global generator in a state another part of the program depends on.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch


def derive_seed(*entropy: int) -> int:
    """A 32-bit seed derived from integers with numpy's ``SeedSequence``.

    Used for ``derive_seed(seed, epoch)`` (the trainer's epoch generators, the classifier's dropout) and
    ``derive_seed(study_seed, trial_number)`` (a sweep trial's TPE sampler).

    Args:
        entropy: the integers (e.g. a run seed and an epoch number); order matters.

    Returns:
        An integer in ``[0, 2**32)``.
    """
    return int(np.random.SeedSequence(list(entropy)).generate_state(1, dtype=np.uint32)[0])


@contextmanager
def torch_global_seed(seed: int) -> Iterator[None]:
    """Seed torch's global CPU generator for the block; restore its previous state on exit.

    For what cannot take an explicit generator (``nn.Module`` initialisation, ``nn.Dropout``).

    Args:
        seed: the seed of the block.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block on ``n`` torch intra-op threads; restore the previous count on exit.

    Not randomness, but the other input a seeded float computation's result depends on: the thread count
    sets how sums are split, and a training run amplifies the last-bit differences (see
    :data:`wat.eval_classifier.CLASSIFIER_THREADS`).

    Args:
        n: the thread count inside the block.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
