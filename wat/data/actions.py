"""The parametric action library of the embedded synthetic dataset.

Each action is a small declarative recipe over SMPL axis-angle channels ``(joint, axis)``:

* ``start`` / ``end``: named postures; the motion blends from one to the other with a C² smoothstep,
  so actions do not all end where they start (sitting down ends seated, standing up starts seated).
* ``osc``: periodic components ``(joint, axis, amplitude, frequency_hz, phase, gate)``. ``gate`` is
  ``"env"`` (active from the first frame and fading out before the end, so that a history already
  carries the action's own dynamics) or the index of an ``arc`` whose plateau gates it (waving only
  while the arm is up).
* ``arcs``: one-shot gestures ``(window_start, window_end, {(joint, axis): amplitude})`` with a smooth
  rise / hold / fall plateau over the normalised action time ``u in [0, 1]``. A window may start
  before 0: the gesture is then already under way in the first frames.
* ``duration_s``: the action's own duration range in seconds (before subject tempo).

Channels are named by SMPL joint index (see :mod:`wat.data.skeleton`) and axis ``0, 1, 2`` = x, y, z of
the joint's axis-angle vector. The numbers are hand-tuned to look like the motion they name; they
are not fitted to any dataset.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# SMPL joint indices used below.
ROOT, LHIP, RHIP, SPINE1, LKNEE, RKNEE, SPINE2, LANK, RANK, SPINE3 = range(10)
NECK, LCOL, RCOL, HEAD, LSH, RSH, LELB, RELB, LWR, RWR = 12, 13, 14, 15, 16, 17, 18, 19, 20, 21
X, Y, Z = 0, 1, 2

Channel = tuple[int, int]

_STAND: dict[Channel, float] = {(LSH, Z): -1.25, (RSH, Z): 1.25, (LELB, Y): -0.15, (RELB, Y): 0.15}

POSTURES: dict[str, dict[Channel, float]] = {
    "stand": dict(_STAND),
    "sit": {
        **_STAND,
        (LHIP, X): -1.45, (RHIP, X): -1.45, (LKNEE, X): 1.5, (RKNEE, X): 1.5,
        (SPINE1, X): 0.12, (LSH, X): -0.45, (RSH, X): -0.45, (LELB, Y): -0.6, (RELB, Y): 0.6,
    },
    "kneel": {
        **_STAND,
        (LHIP, X): -1.35, (LKNEE, X): 1.45, (RHIP, X): 0.15, (RKNEE, X): 1.7, (RANK, X): 0.5,
        (SPINE1, X): 0.1,
    },
    "guard": {
        **_STAND,
        (LSH, X): -0.7, (RSH, X): -0.7, (LELB, Y): -1.9, (RELB, Y): 1.9, (LSH, Z): -1.0,
        (RSH, Z): 1.0, (LKNEE, X): 0.25, (RKNEE, X): 0.25, (LHIP, X): -0.2, (RHIP, X): -0.2,
    },
    "hold": {  # both hands holding an object in front of the chest (GRAB-like)
        **_STAND,
        (LSH, X): -0.55, (RSH, X): -0.55, (LELB, Y): -1.3, (RELB, Y): 1.3, (LSH, Z): -1.05,
        (RSH, Z): 1.05,
    },
    "lean": {**_STAND, (SPINE1, X): 0.35, (SPINE2, X): 0.25, (LKNEE, X): 0.3, (RKNEE, X): 0.3},
}


@dataclass(frozen=True)
class Action:
    """One action recipe (see the module docstring for the meaning of each field)."""

    start: str
    end: str
    duration_s: tuple[float, float]
    osc: tuple[tuple[int, int, float, float, float, str | int], ...] = ()
    arcs: tuple[tuple[float, float, dict[Channel, float]], ...] = ()
    settle: float = 0.85
    extra_start: dict[Channel, float] = field(default_factory=dict)


def _legs(amp_hip: float, amp_knee: float, f: float, gate: str | int = "env") -> tuple:
    """Alternating leg swing of a gait cycle."""
    return (
        (LHIP, X, amp_hip, f, 0.0, gate), (RHIP, X, amp_hip, f, 3.1416, gate),
        (LKNEE, X, amp_knee, f, 1.2, gate), (RKNEE, X, amp_knee, f, 4.34, gate),
        (LSH, X, 0.5 * amp_hip, f, 3.1416, gate), (RSH, X, 0.5 * amp_hip, f, 0.0, gate),
    )


ACTIONS: dict[str, Action] = {
    "stand": Action("stand", "stand", (1.5, 5.0),
                    osc=((ROOT, Z, 0.04, 0.3, 0.0, "env"), (SPINE1, Z, 0.05, 0.3, 1.0, "env"),
                         (NECK, Y, 0.15, 0.2, 0.0, "env"), (LHIP, Z, 0.05, 0.3, 0.0, "env"),
                         (RHIP, Z, 0.05, 0.3, 0.0, "env"))),
    "walk": Action("stand", "stand", (2.0, 5.0), osc=_legs(0.45, 0.35, 0.9) + ((ROOT, Y, 0.06, 0.9, 0.0, "env"),),
                   extra_start={(LKNEE, X): 0.35, (RKNEE, X): 0.35}),
    "run": Action("stand", "stand", (1.6, 4.0), osc=_legs(0.8, 0.7, 1.45),
                  extra_start={(LELB, Y): -1.3, (RELB, Y): 1.3, (SPINE1, X): 0.2, (LKNEE, X): 0.6,
                               (RKNEE, X): 0.6}),
    "jog": Action("stand", "stand", (1.8, 4.5), osc=_legs(0.35, 0.9, 1.3),
                  extra_start={(LELB, Y): -1.1, (RELB, Y): 1.1, (LKNEE, X): 0.7, (RKNEE, X): 0.7}),
    "wave": Action("stand", "stand", (1.8, 3.8), arcs=((-0.1, 0.8, {(RSH, Z): -1.7, (RELB, Y): 1.2}),),
                   osc=((RELB, Y, 0.45, 1.8, 0.0, 0), (RWR, Z, 0.3, 1.8, 1.0, 0))),
    "drink": Action("stand", "stand", (2.0, 5.0),
                    arcs=((-0.05, 0.85, {(RSH, X): -0.55, (RSH, Z): 0.35, (RELB, Y): 2.0}),
                          (0.25, 0.65, {(NECK, X): -0.3, (HEAD, X): -0.2})),
                    osc=((RWR, X, 0.15, 0.6, 0.0, 0),)),
    "squat": Action("stand", "stand", (2.0, 4.5),
                    arcs=((-0.15, 0.8, {(LSH, X): -1.2, (RSH, X): -1.2, (SPINE1, X): 0.3}),),
                    osc=((LHIP, X, -0.8, 0.55, -1.57, "env"), (RHIP, X, -0.8, 0.55, -1.57, "env"),
                         (LKNEE, X, 1.0, 0.55, -1.57, "env"), (RKNEE, X, 1.0, 0.55, -1.57, "env")),
                    extra_start={(LHIP, X): -0.8, (RHIP, X): -0.8, (LKNEE, X): 1.0, (RKNEE, X): 1.0}),
    "jump": Action("stand", "stand", (1.6, 3.0),
                   arcs=((-0.2, 0.45, {(LHIP, X): -0.9, (RHIP, X): -0.9, (LKNEE, X): 1.3, (RKNEE, X): 1.3,
                                       (SPINE1, X): 0.35}),
                         (0.2, 0.75, {(LSH, Z): 1.8, (RSH, Z): -1.8}),
                         (0.5, 0.95, {(LKNEE, X): 0.8, (RKNEE, X): 0.8, (LHIP, X): -0.5, (RHIP, X): -0.5}))),
    "kick": Action("stand", "stand", (1.4, 3.4),
                   arcs=((-0.1, 0.55, {(RHIP, X): -0.5, (RKNEE, X): 1.1}),
                         (0.25, 0.8, {(RHIP, X): -0.8, (LSH, Z): 0.5, (RSH, Z): -0.5})),
                   extra_start={(RKNEE, X): 0.4, (LSH, Z): 0.3, (RSH, Z): -0.3}),
    "side_kick": Action("stand", "stand", (1.7, 3.2),
                        arcs=((0.05, 0.7, {(RHIP, Z): -0.9, (RKNEE, X): 0.5, (SPINE1, Z): -0.3}),),
                        extra_start={(SPINE1, Z): -0.15, (LSH, Z): 0.4, (RSH, Z): -0.4}),
    "throw": Action("stand", "stand", (1.6, 3.2),
                    arcs=((-0.1, 0.4, {(RSH, X): 0.6, (RSH, Z): -1.3, (RELB, Y): 1.0, (SPINE2, Y): -0.4}),
                          (0.35, 0.7, {(RSH, X): -1.1, (RSH, Z): -0.8, (SPINE2, Y): 0.3, (SPINE1, X): 0.25}))),
    "sit_down": Action("stand", "sit", (1.8, 4.0), settle=0.8,
                       osc=((SPINE1, X, 0.15, 0.5, 0.0, "env"),),
                       arcs=((0.1, 0.6, {(SPINE1, X): 0.35, (LSH, X): -0.4, (RSH, X): -0.4}),)),
    "stand_up": Action("sit", "stand", (1.8, 4.0), settle=0.8,
                       osc=((SPINE1, X, 0.12, 0.5, 1.0, "env"),),
                       arcs=((-0.1, 0.55, {(SPINE1, X): 0.45, (SPINE2, X): 0.2}),)),
    "reach": Action("stand", "stand", (1.5, 4.0),
                    arcs=((-0.05, 0.8, {(SPINE1, X): 0.6, (SPINE2, X): 0.3, (RSH, X): -1.1, (RSH, Z): -0.4,
                                        (LKNEE, X): 0.5, (RKNEE, X): 0.5, (LHIP, X): -0.4, (RHIP, X): -0.4}),)),
    "punch": Action("guard", "guard", (1.5, 4.0),
                    osc=((RSH, X, -0.5, 1.4, 0.0, "env"), (RELB, Y, -0.9, 1.4, 0.0, "env"),
                         (LSH, X, -0.5, 1.4, 3.14, "env"), (LELB, Y, 0.9, 1.4, 3.14, "env"),
                         (SPINE2, Y, 0.25, 1.4, 0.0, "env"))),
    "bend": Action("stand", "stand", (1.5, 4.0),
                   arcs=((-0.05, 0.8, {(SPINE1, X): 0.55, (SPINE2, X): 0.45, (SPINE3, X): 0.3, (NECK, X): 0.2}),)),
    "cheer": Action("stand", "stand", (1.8, 3.8), arcs=((-0.1, 0.8, {(LSH, Z): 2.3, (RSH, Z): -2.3}),),
                    osc=((LELB, Y, 0.5, 2.0, 0.0, 0), (RELB, Y, 0.5, 2.0, 0.0, 0), (ROOT, X, 0.05, 2.0, 0.0, 0))),
    "salute": Action("stand", "stand", (1.6, 3.4),
                     arcs=((-0.05, 0.8, {(RSH, Z): -1.2, (RSH, Y): -0.6, (RELB, Y): 2.2, (RWR, X): -0.3}),)),
    "shake_fist": Action("stand", "stand", (1.8, 3.8),
                         arcs=((-0.1, 0.8, {(RSH, X): -1.2, (RSH, Z): -0.3, (RELB, Y): 1.4}),),
                         osc=((RELB, Y, 0.35, 2.6, 0.0, 0), (RSH, X, 0.15, 2.6, 0.5, 0))),
    "butt_kicks": Action("stand", "stand", (1.5, 4.0),
                         osc=((LKNEE, X, 1.0, 1.3, 0.0, "env"), (RKNEE, X, 1.0, 1.3, 3.14, "env"),
                              (LSH, X, 0.3, 1.3, 3.14, "env"), (RSH, X, 0.3, 1.3, 0.0, "env")),
                         extra_start={(LKNEE, X): 1.0, (RKNEE, X): 1.0}),
    "hop": Action("stand", "stand", (1.6, 3.2),
                  osc=((RKNEE, X, 0.35, 1.7, 0.0, "env"), (RHIP, X, -0.2, 1.7, 0.0, "env"),
                       (ROOT, X, 0.06, 1.7, 0.0, "env")),
                  arcs=((-0.2, 0.8, {(LKNEE, X): 1.3, (LHIP, X): -0.4, (LSH, Z): 0.6, (RSH, Z): -0.6}),)),
    "stretch": Action("stand", "stand", (2.0, 5.0),
                      arcs=((0.0, 0.85, {(LSH, Z): 2.5, (RSH, Z): -2.5, (SPINE1, X): -0.2, (SPINE2, X): -0.15,
                                         (NECK, X): -0.2}),)),
    "kneel": Action("stand", "kneel", (1.8, 4.0), settle=0.8, osc=((SPINE1, X, 0.1, 0.6, 0.0, "env"),)),
    "step": Action("stand", "stand", (1.4, 2.8), osc=_legs(0.4, 0.3, 0.7)[:4],
                   arcs=((0.0, 0.6, {(RHIP, X): -0.3, (RKNEE, X): 0.3}),)),
    "catch": Action("stand", "stand", (1.6, 3.2),
                    arcs=((-0.1, 0.55, {(LSH, X): -1.3, (RSH, X): -1.3, (LSH, Z): 0.5, (RSH, Z): -0.5,
                                        (LELB, Y): -0.5, (RELB, Y): 0.5}),
                          (0.4, 0.8, {(LELB, Y): -1.0, (RELB, Y): 1.0, (SPINE1, X): 0.2}))),
    "place": Action("hold", "stand", (1.5, 4.0),
                    arcs=((0.0, 0.7, {(SPINE1, X): 0.5, (LSH, X): -0.5, (RSH, X): -0.5, (LKNEE, X): 0.4,
                                      (RKNEE, X): 0.4}),)),
    # GRAB-like object interactions.
    "pass": Action("hold", "stand", (2.0, 6.0),
                   arcs=((-0.05, 0.6, {(RSH, X): -0.8, (RSH, Z): -0.5, (RELB, Y): -0.9, (SPINE2, Y): -0.3}),)),
    "lift": Action("stand", "hold", (2.0, 6.0), settle=0.85,
                   arcs=((-0.1, 0.5, {(SPINE1, X): 0.5, (LKNEE, X): 0.5, (RKNEE, X): 0.5, (LSH, X): -0.5,
                                      (RSH, X): -0.5}),)),
    "inspect": Action("hold", "hold", (2.5, 7.0),
                      osc=((LWR, Y, 0.5, 0.4, 0.0, "env"), (RWR, Y, 0.5, 0.4, 0.0, "env"),
                           (HEAD, Y, 0.25, 0.3, 1.0, "env"), (NECK, X, 0.15, 0.35, 0.0, "env")),
                      arcs=((0.05, 0.8, {(LSH, X): -0.35, (RSH, X): -0.35, (LELB, Y): -0.4, (RELB, Y): 0.4}),)),
}
