"""Quasi-random exploration, then TPE (the tuning playbook's order), deterministic given a seed.

Optuna has no built-in "first N quasi-random, then TPE" sampler (``QMCSampler`` draws its first
trial at random and counts its samples in the storage; ``TPESampler``'s start-up trials are
random). :class:`QMCThenTPESampler` does both phases from the trial *number*:

* trials ``0 .. qmc_trials-1`` take point ``number`` of one scrambled Sobol (or Halton) sequence over
  the spec's whole search space, seeded by the study seed. A trial's parameters therefore do not
  depend on which worker runs it or in which order trials finish;
* later trials are sampled by a ``TPESampler`` seeded from ``(seed, number)``; its start-up phase is
  the QMC phase (the shipped specs set ``tpe.n_startup_trials: 0``). Under parallel workers TPE's
  proposal still depends on which trials had finished when the trial started (``constant_liar``
  accounts for the running ones).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.samplers import BaseSampler, TPESampler
from optuna.study import Study
from optuna.trial import FrozenTrial, TrialState

from wat.rng import derive_seed


def qmc_points(n_dims: int, n: int, *, seed: int, qmc_type: str, scramble: bool) -> np.ndarray:
    """The first ``n`` points of a (scrambled) Sobol or Halton sequence in ``[0, 1)^n_dims``.

    Returns:
        ``(n, n_dims)`` array; row ``i`` is the same for every ``n > i`` (the sequence is prefix-stable).
    """
    from scipy.stats import qmc

    if qmc_type == "sobol":
        m = max(0, math.ceil(math.log2(max(n, 1))))  # whole powers of two keep Sobol's balance (no warning)
        return qmc.Sobol(n_dims, scramble=scramble, seed=seed).random_base2(m)[:n]
    return qmc.Halton(n_dims, scramble=scramble, seed=seed).random(n)


def from_unit(u: float, dist: BaseDistribution) -> Any:
    """Map ``u`` in ``[0, 1)`` to a value of ``dist`` (log scales, steps and categories honoured)."""
    if isinstance(dist, CategoricalDistribution):
        return dist.choices[min(int(u * len(dist.choices)), len(dist.choices) - 1)]
    if not isinstance(dist, (FloatDistribution, IntDistribution)):
        raise TypeError(f"unsupported distribution {dist!r}")
    is_int = isinstance(dist, IntDistribution)
    low, high = float(dist.low), float(dist.high)
    if is_int:  # each integer owns an equal share of the (log) line
        low, high = low - 0.5, high + 0.5
    if dist.log:
        x = math.exp(math.log(low) + u * (math.log(high) - math.log(low))) if low > 0 else low + u * (high - low)
    else:
        x = low + u * (high - low)
    if dist.step is not None:
        k = round((x - dist.low) / dist.step)
        x = dist.low + min(max(k, 0), int((dist.high - dist.low) // dist.step)) * dist.step
    x = min(max(x, dist.low), dist.high)
    return int(round(x)) if is_int else float(x)


class QMCThenTPESampler(BaseSampler):
    """Point ``number`` of a seeded QMC sequence for the first ``qmc_trials`` trials, TPE afterwards.

    Args:
        space: the spec's search space, ``name -> distribution`` (its order fixes the QMC dimensions).
        qmc_trials: trials of the quasi-random phase.
        seed: the study seed.
        qmc: ``{qmc_type: sobol | halton, scramble: bool}``.
        tpe: keyword arguments of ``optuna.samplers.TPESampler`` (``seed`` excluded).
    """

    def __init__(self, *, space: Mapping[str, BaseDistribution], qmc_trials: int, seed: int,
                 qmc: Mapping[str, Any], tpe: Mapping[str, Any]) -> None:
        self._space = dict(space)
        self._qmc_trials = qmc_trials
        self._seed = seed
        self._qmc = dict(qmc)
        self._tpe_kwargs = dict(tpe)
        self._tpe: dict[int, TPESampler] = {}

    def _is_qmc(self, trial: FrozenTrial) -> bool:
        return trial.number < self._qmc_trials

    def _tpe_for(self, number: int) -> TPESampler:
        if number not in self._tpe:
            self._tpe[number] = TPESampler(seed=derive_seed(self._seed, number), **self._tpe_kwargs)
        return self._tpe[number]

    def qmc_params(self, number: int) -> dict[str, Any]:
        """The parameters of QMC trial ``number``."""
        u = qmc_points(len(self._space), number + 1, seed=self._seed, qmc_type=self._qmc["qmc_type"],
                       scramble=bool(self._qmc["scramble"]))[number]
        return {name: from_unit(float(x), dist) for x, (name, dist) in zip(u, self._space.items(), strict=True)}

    def infer_relative_search_space(self, study: Study, trial: FrozenTrial) -> dict[str, BaseDistribution]:
        if self._is_qmc(trial):
            return dict(self._space)
        return self._tpe_for(trial.number).infer_relative_search_space(study, trial)

    def sample_relative(self, study: Study, trial: FrozenTrial,
                        search_space: dict[str, BaseDistribution]) -> dict[str, Any]:
        if self._is_qmc(trial):
            params = self.qmc_params(trial.number)
            return {k: v for k, v in params.items() if k in search_space}
        return self._tpe_for(trial.number).sample_relative(study, trial, search_space)

    def sample_independent(self, study: Study, trial: FrozenTrial, param_name: str,
                           param_distribution: BaseDistribution) -> Any:
        return self._tpe_for(trial.number).sample_independent(study, trial, param_name, param_distribution)

    def before_trial(self, study: Study, trial: FrozenTrial) -> None:
        self._tpe_for(trial.number).before_trial(study, trial)

    def after_trial(self, study: Study, trial: FrozenTrial, state: TrialState,
                    values: Sequence[float] | None) -> None:
        self._tpe_for(trial.number).after_trial(study, trial, state, values)
        self._tpe.pop(trial.number, None)

    def reseed_rng(self) -> None:
        """Nothing to reseed: every trial's randomness is derived from ``(seed, number)``."""


def make_optuna_sampler(sampler: Mapping[str, Any], space: Mapping[str, BaseDistribution]) -> QMCThenTPESampler:
    """The sampler of a spec's ``sampler`` section (``seed``, ``qmc_trials``, ``qmc``, ``tpe``)."""
    return QMCThenTPESampler(space=space, qmc_trials=int(sampler["qmc_trials"]), seed=int(sampler["seed"]),
                             qmc=sampler["qmc"], tpe=sampler["tpe"])
