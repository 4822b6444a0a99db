"""Results of a study: config overlays of the best trial(s), Optuna's matplotlib plots, a Markdown summary.

Overlays. The best trial becomes ``<paths.output_dir>/sweeps/overlays/sweep/<study>.yaml`` (never the
source tree; a copy stays in the study's output folder as ``best.yaml``): a ``# @package _global_``
config holding the trial's overrides, group choices as ``override /group: option`` entries of its
defaults list and values as keys, so ``python -m wat.run +sweep=<study>`` (or the compose API with
``+sweep=<study>``) composes the trial's config again (same config hash). Overrides of ``paths``,
``tracking`` and ``hydra`` say where a run logs, not what it computes, and are left out.

Multi-objective studies export every Pareto trial as ``<study>_pareto_<k>.yaml`` (``k = 0`` is best
on the first objective) and, as ``<study>.yaml``, the *compromise* trial: the Pareto trial nearest
the utopia point once each objective is min-max normalised over the Pareto set.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import yaml
from omegaconf import OmegaConf
from optuna.trial import FrozenTrial, TrialState

from sweeps.spec import Spec, SweepError
from wat.config import NON_SEMANTIC
from wat.files import atomic_write

log = logging.getLogger("sweeps")


def overlay(overrides: Sequence[str], groups: Collection[str]) -> dict[str, Any]:
    """Hydra overrides as the body of a ``_global_`` config (later overrides win, as in Hydra).

    Args:
        overrides: ``["trainer=debug", "trainer.epochs=3", "dataset.weights.rnn.rec=12.5", ...]``.
        groups: the config groups (``Hydra``'s runtime choices); an override of one becomes a
            defaults-list entry.

    Returns:
        ``{"defaults": [{"override /trainer": "debug"}, ...], "trainer": {"epochs": 3}, ...}``.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    defaults: dict[str, Any] = {}
    body = OmegaConf.create()
    for o in OverridesParser.create().parse_overrides(list(overrides)):
        key = o.key_or_group
        if key.replace("/", ".").split(".")[0] in NON_SEMANTIC:
            continue
        if o.is_sweep_override() or o.is_delete() or o.package is not None:
            raise SweepError(f"override {o.input_line!r} cannot be written into a config overlay")
        if key in groups:
            defaults.pop(f"/{key}", None)
            defaults.pop(f"override /{key}", None)
            defaults[f"{'' if o.is_add() else 'override '}/{key}"] = o.value()
        else:
            OmegaConf.update(body, key, o.value(), merge=False)
    out: dict[str, Any] = {"defaults": [{k: v} for k, v in defaults.items()]} if defaults else {}
    out.update(OmegaConf.to_container(body))
    return out


def overlay_text(body: Mapping[str, Any], comments: Sequence[str]) -> str:
    """The overlay file: the ``_global_`` package header, comment lines, then the YAML body."""
    head = "".join(f"# {c}\n" for c in comments)
    return f"# @package _global_\n{head}" + yaml.safe_dump(dict(body), sort_keys=False, default_flow_style=False)


def ranked_best(study: optuna.Study, spec: Spec) -> list[FrozenTrial]:
    """The best trial (single objective) or the Pareto set sorted best-first on the first objective."""
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not complete:
        return []
    if not spec.multi_objective:
        return [study.best_trial]
    sign = -1.0 if spec.objectives[0].direction == "maximize" else 1.0
    return sorted(study.best_trials, key=lambda t: (sign * t.values[0], t.number))


def compromise(trials: Sequence[FrozenTrial], directions: Sequence[str]) -> FrozenTrial:
    """The trial nearest the utopia point after min-max normalising every objective over ``trials``."""
    loss = np.array([t.values for t in trials], dtype=float) * np.array(
        [-1.0 if d == "maximize" else 1.0 for d in directions])  # (N, M), lower is better
    span = loss.max(axis=0) - loss.min(axis=0)
    norm = (loss - loss.min(axis=0)) / np.where(span > 0, span, 1.0)
    return trials[int(np.argmin(np.linalg.norm(norm, axis=1)))]


def _describe(t: FrozenTrial, spec: Spec) -> str:
    vals = ", ".join(f"{o.metric} = {v:.6g}" for o, v in zip(spec.objectives, t.values, strict=True))
    return f"trial {t.number}: {vals}"


def write_overlays(study: optuna.Study, spec: Spec, name: str, out_dir: Path, sweep_dir: Path,
                   groups_of: Callable[[Sequence[str]], Collection[str]]) -> dict[str, Path]:
    """Write the best (or compromise) and Pareto overlays; returns ``{overlay name: overlay path}``.

    The overlays go to ``sweep_dir`` (``wat.config.overlay_dir``: under the output folder, where
    ``+sweep=<name>`` finds them; never the source tree), a copy of each into the study folder ``out_dir``.
    ``groups_of(overrides)`` gives the config groups of a trial's composition.
    """
    best = ranked_best(study, spec)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    for old in [*sweep_dir.glob(f"{name}_pareto_*.yaml"), *out_dir.glob("pareto_*.yaml")]:
        old.unlink()
    if not best:
        return {}
    chosen = compromise(best, spec.directions) if spec.multi_objective else best[0]
    items = [(name, "best.yaml", chosen, "best trial" if not spec.multi_objective else "compromise Pareto trial")]
    if spec.multi_objective:
        items += [(f"{name}_pareto_{k}", f"pareto_{k}.yaml", t, f"Pareto trial {k}") for k, t in enumerate(best)]
    out = {}
    for overlay_name, copy_name, t, what in items:
        overrides = t.user_attrs["overrides"]
        text = overlay_text(overlay(overrides, groups_of(overrides)), [
            f"{what} of study {name} ({spec.source}), {_describe(t, spec)}",
            "params: " + ", ".join(f"{k} = {v!r}" for k, v in t.params.items()),
            f"use: python -m wat.run +sweep={overlay_name} (with the same paths.output_dir)"])
        atomic_write(out_dir / copy_name, lambda f, text=text: f.write_text(text))
        atomic_write(sweep_dir / f"{overlay_name}.yaml", lambda f, text=text: f.write_text(text))
        out[overlay_name] = sweep_dir / f"{overlay_name}.yaml"
    return out


def _varied(trials: Sequence[FrozenTrial]) -> list[str]:
    names = sorted({k for t in trials for k in t.params})
    return [k for k in names if len({repr(t.params.get(k)) for t in trials}) > 1]


def plots(study: optuna.Study, spec: Spec, out_dir: Path) -> dict[str, str]:
    """Optimisation history, parameter importances and (multi-objective) the Pareto front as PNGs.

    Returns:
        ``{plot name: file name}``, or ``"skipped: <reason>"`` for a plot that could not be made.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    names = [o.metric for o in spec.objectives]
    todo: dict[str, Callable[[], Any] | str] = {}
    if not complete:
        todo["history"] = "skipped: no COMPLETE trial"
    elif spec.multi_objective:
        for i, m in enumerate(names):
            todo[f"history_{m}"] = lambda i=i, m=m: ovm.plot_optimization_history(
                study, target=lambda t: t.values[i], target_name=m)
    else:
        todo["history"] = lambda: ovm.plot_optimization_history(study, target_name=names[0])
    if len(complete) < 2 or len(_varied(complete)) < 2:
        todo["importances"] = "skipped: needs 2+ COMPLETE trials and 2+ varied parameters"
    else:
        todo["importances"] = lambda: ovm.plot_param_importances(
            study, target=(lambda t: t.values[0]) if spec.multi_objective else None, target_name=names[0])
    if spec.multi_objective:
        todo["pareto"] = (lambda: ovm.plot_pareto_front(study, target_names=names)) if complete else \
            "skipped: no COMPLETE trial"
    out = {}
    for key, make in todo.items():
        if isinstance(make, str):
            out[key] = make
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Optuna marks its matplotlib plots experimental
                ax = make()
            fig = (ax.flat[0] if isinstance(ax, np.ndarray) else ax).figure
            fig.savefig(out_dir / f"{key}.png", dpi=110, bbox_inches="tight")
            plt.close(fig)
            out[key] = f"{key}.png"
        except Exception as exc:  # a plot must not lose the study's other results
            out[key] = f"skipped: {type(exc).__name__}: {exc}"
            plt.close("all")
    return out


def _cell(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


TEST_COLUMNS = ("acc", "fid_tr", "fid_te", "div", "div_w", "ade", "ade_w")
"""Test-split metrics the summary shows for the selected trials (all of them are on the parent run)."""


def summary_md(study: optuna.Study, spec: Spec, *, name: str, storage: str, command: str,
               overlays: Mapping[str, Path], plot_files: Mapping[str, str],
               tested: Mapping[int, Mapping[str, float]] | None = None) -> str:
    """A short Markdown report: trials by state, best values and parameters, the selected trials' test
    metrics (``tested``: trial number -> test-split metrics), how to reproduce."""
    trials = study.get_trials(deepcopy=False)
    counts = {s.name: sum(t.state == s for t in trials) for s in TrialState}
    interrupted = sum("interrupted" in t.user_attrs for t in trials)
    best = ranked_best(study, spec)
    obj = ", ".join(f"{o.direction} {o.metric}" for o in spec.objectives)
    lines = [f"# Study `{name}`", "", spec.description, "",
             f"- spec: `{spec.source}`; objective(s): {obj}; storage: `{storage}`",
             f"- command: `{command}`",
             f"- trials: {len(trials)} (" + ", ".join(f"{k} {v}" for k, v in counts.items() if v) +
             (f"; {interrupted} interrupted and retried" if interrupted else "") + ")", ""]
    pnames = [p.name for p in spec.space]
    header = ["trial", *[o.metric for o in spec.objectives], *pnames]
    if best:
        title = "Best trial" if not spec.multi_objective else "Pareto front (best first on the first objective)"
        lines += [f"## {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join([str(t.number), *map(_cell, t.values), *(_cell(t.params.get(p)) for p in pnames)])
                  + " |" for t in best]
        if tested:
            cols = [c for c in TEST_COLUMNS if any(c in m for m in tested.values())]
            lines += ["", "Test split (evaluated once, for the selected trial(s) only, after the selection on the "
                      "validation split; the parent run holds every test metric as `test_<metric>`, step = trial):",
                      "", "| trial | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 1)]
            lines += ["| " + " | ".join([str(n), *(_cell(m.get(c, "")) for c in cols)]) + " |"
                      for n, m in sorted(tested.items())]
        lines += ["", "Reproduce (the overlay holds the trial's overrides):", ""]
        lines += [f"- `python -m wat.run +sweep={k}` (`{v}`)" for k, v in overlays.items()]
        lines += ["", "This trains the configuration again as a normal run (validation split held out, unless "
                  "`dataset.val=null`) and evaluates it on the test split; the trials themselves ran with "
                  "`eval.test=false`.", ""]
    else:
        lines += ["No trial completed: no overlay was written.", ""]
    lines += ["## All trials", "", "| trial | state | " + " | ".join([*[o.metric for o in spec.objectives], *pnames])
              + " | seconds | note |", "|" + "---|" * (4 + len(spec.objectives) + len(pnames))]
    for t in trials:
        vals = list(map(_cell, t.values)) if t.values and t.state == TrialState.COMPLETE else [""] * len(
            spec.objectives)
        note = t.user_attrs.get("interrupted") or t.user_attrs.get("error") or (
            f"pruned at epoch {t.user_attrs['pruned_at_epoch']}" if "pruned_at_epoch" in t.user_attrs else "")
        if "retry_of" in t.user_attrs:
            note = f"retry of trial {t.user_attrs['retry_of']}" + (f"; {note}" if note else "")
        note = note.replace("|", "/").replace("\n", " ")[:160]
        lines.append("| " + " | ".join([str(t.number), t.state.name, *vals, *(_cell(t.params.get(p, ""))
                                                                            for p in pnames),
                                        _cell(t.user_attrs.get("seconds", "")), note]) + " |")
    lines += ["", "## Plots", ""]
    lines += [f"![{k}]({v})" if not v.startswith("skipped") else f"- {k}: {v}" for k, v in plot_files.items()]
    return "\n".join(lines) + "\n"
