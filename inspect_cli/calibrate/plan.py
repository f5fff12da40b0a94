"""Which steps of `calibrate all` a rig's sensors allow, why the others are skipped, and what stays at CAD.

c2c needs a stereo pair, l2c a camera and a LiDAR, l2l and s2v a LiDAR on the boom and one on the cabin
(:meth:`~inspect_cli.rig.Rig.sweep_lidars`). A skipped step leaves what it would have calibrated at the
rig's nominal (CAD) value: the plan names those parts, the run logs them, writes them to the report
(``plan.json``) and to the rig's notes, so a user sees which of the rig is measured and which is drawn.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

from ..errors import RigError
from ..rig import Rig, Transform, transform_name

log = logging.getLogger(__name__)

STEPS = ("c2c", "l2c", "l2l", "s2v")
"""The steps of `calibrate all`, in order."""


@dataclass(frozen=True)
class Skipped:
    """A step the rig's sensors do not allow."""

    step: str
    """``c2c``, ``l2c``, ``l2l`` or ``s2v``."""
    why: str
    """The sensors it needs and the rig lacks (the rig's own "needs" message)."""


@dataclass(frozen=True)
class CalibrationPlan:
    """The steps of `calibrate all` for one rig."""

    steps: tuple[str, ...]
    """The steps that run, in order."""
    skipped: tuple[Skipped, ...]
    """The steps that do not, each with why."""
    stereo: tuple[str, str] | None
    """The stereo pair (reference, other) c2c calibrates; None when c2c is skipped."""
    sweep: tuple[str, str] | None
    """The boom sweep's (boom LiDAR, cabin LiDAR) for l2l and s2v; None when they are skipped."""

    def runs(self, step: str) -> bool:
        """Whether ``step`` runs."""
        return step in self.steps

    def summary(self, cad: list[str]) -> dict:
        """The plan as the report's ``plan.json`` holds it, with ``cad``: the parts left at CAD quality."""
        return {
            "steps": list(self.steps),
            "skipped": [{"step": s.step, "why": s.why} for s in self.skipped],
            "stereo": None if self.stereo is None else list(self.stereo),
            "sweep_lidars": None if self.sweep is None else list(self.sweep),
            "cad_quality": cad,
        }


def _why(check) -> str | None:
    try:
        check()
    except RigError as err:
        return str(err)
    return None


def plan_for(rig: Rig) -> CalibrationPlan:
    """The steps ``rig``'s sensors allow (see the module docstring).

    Raises
    ------
    RigError
        When no step can run: the message says what each step needs.
    """
    why = {
        "c2c": _why(lambda: (rig.needs("c2c", cameras=2), rig.needs("c2c", stereo=True))),
        "l2c": _why(lambda: rig.needs("l2c", cameras=1, lidars=1)),
        "l2l": _why(lambda: rig.sweep_lidars("l2l")),
        "s2v": _why(lambda: rig.sweep_lidars("s2v")),
    }
    steps = tuple(s for s in STEPS if why[s] is None)
    if not steps:
        raise RigError(
            f"calibrate all: rig '{rig.name}'{f' ({rig.source})' if rig.source else ''} has no sensors any "
            f"step can calibrate: {'; '.join(why[s] for s in STEPS)}"
        )
    return CalibrationPlan(
        steps,
        tuple(Skipped(s, w) for s, w in why.items() if w is not None),
        rig.stereo_pair if "c2c" in steps else None,
        rig.sweep_lidars("l2l") if "l2l" in steps else None,
    )


def cad_parts(rig: Rig) -> list[str]:
    """The parts of ``rig`` still at their nominal (CAD) values: every sensor's link transform and the boom
    joint whose source is ``nominal`` (what no step of the run measured)."""
    out = []
    for s in [*rig.cameras, *rig.lidars]:
        link = rig.links.get(s)
        t = None if link is None else rig.transforms.get(transform_name(link, s))
        if t is not None and t.source == "nominal":
            out.append(t.name)
    if rig.boom_joint.source == "nominal":
        out.append("boom_joint")
    return out


def lidars_follow_the_camera(rig: Rig, camera: str) -> Rig:
    """Without s2v, each LiDAR on ``camera``'s link placed through l2c's ``T_<camera>_<lidar>`` from the
    camera's mount, so that the prior (LiDAR) and the survey (cameras) agree to l2c's accuracy; both are
    then at the camera mount's (CAD) quality instead of each at its own.

    The LiDAR's link transform keeps ``nominal`` as its source only when the camera's mount is nominal.
    """
    link = rig.links.get(camera)
    if link is None:
        return rig
    for lid in rig.lidars:
        name = transform_name(camera, lid)
        own = transform_name(link, lid)
        if rig.links.get(lid) != link or name not in rig.transforms or own not in rig.transforms:
            continue
        T = rig.T_link_sensor(camera) @ rig.transforms[name].matrix
        mount = rig.transforms.get(transform_name(link, camera))
        src = "nominal" if mount is None or mount.source == "nominal" else rig.transforms[name].source
        rig = rig.with_transform(Transform(own, T, None, None, None, src, (link, lid)))
    return rig


def finish(rig: Rig, plan: CalibrationPlan) -> tuple[Rig, list[str]]:
    """The run's last rig with the skipped steps' consequences: LiDARs placed from the camera when l2c ran
    without s2v, and the rig's notes saying which steps were skipped and which parts stay at CAD quality.

    Returns the rig and the CAD parts (for the report). A run of every step returns ``rig`` unchanged.
    """
    if not plan.skipped:
        return rig, cad_parts(rig)
    if plan.runs("l2c") and not plan.runs("s2v") and rig.stereo_pair is not None:
        rig = lidars_follow_the_camera(rig, rig.stereo_pair[0])
    cad = cad_parts(rig)
    for s in plan.skipped:
        log.warning("calibrate all: %s skipped: %s", s.step, s.why)
    if cad:
        log.warning("calibrate all: at CAD quality (not calibrated): %s", ", ".join(cad))
    note = (
        f"calibrate all skipped {', '.join(s.step for s in plan.skipped)} (the rig lacks their sensors); "
        f"at CAD quality: {', '.join(cad) or 'nothing'}."
    )
    return replace(rig, notes=f"{rig.notes} {note}".strip()), cad


__all__ = [
    "STEPS",
    "CalibrationPlan",
    "Skipped",
    "cad_parts",
    "finish",
    "lidars_follow_the_camera",
    "plan_for",
]
