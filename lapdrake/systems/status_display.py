"""StatusDisplay: the surgical phase, the energy state and the stage flags, shown in Meshcat."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from lapdrake import contract

ENERGY_ON_RGBA = Rgba(1.0, 0.5, 0.0, 1.0)  # Orange: energy granted.
ENERGY_OFF_RGBA = Rgba(0.55, 0.55, 0.6, 0.6)

PHASE_SLIDER = "phase"
PHASE_LABEL = "phase: "
ENERGY_LABEL = "energy: "
STAGES_LABEL = "stages: "


class StatusDisplay(LeafSystem):
    """
    .. pydrake_system::

        name: StatusDisplay
        input_ports:
        - phase
        - energy_command
        - stages (optional)
        - cutting_tip_pose (optional)

    Every `period_s` (default 0.1 s, 10 Hz), and on a forced publish, shows in Meshcat:

    - the phase: a slider `phase` set to the ordinal (`phase`[0], BasicVector(3): ordinal, fraction
      of the phase elapsed, time to the next boundary), and the phase's name as the label of a control
      button `phase: <name>` (Meshcat has no text element; a button's label is the one piece of text
      the controls panel shows, so the label is replaced when the phase changes);
    - the energy state: a sphere at `{path}/energy`, orange while `energy_command` ≥ 0.5 and grey
      otherwise, placed at `p_EB_W` from the cutting instrument's tip (`cutting_tip_pose`,
      AbstractValue[RigidTransform] X_WE) or at `default_p_WB` when that input is unconnected, plus a
      button labelled `energy: ON` / `energy: off`;
    - the stage flags (`stages`, BasicVector of 0/1 named by `stage_names`): a button labelled
      `stages: <names set>`.

    The display has no state: what is currently shown is read back from Meshcat (its button names),
    so several contexts or a restarted simulation cannot disagree with it. Buttons it owns are the ones
    whose names start with `phase: `, `energy: ` or `stages: `; clicking them does nothing.
    """

    def __init__(self, meshcat: Meshcat, *, stage_names: Sequence[str] = (),
                 phase_names: Sequence[str] = contract.PHASES, path: str = "status",
                 p_EB_W: Sequence[float] = (0.0, 0.0, 0.02), default_p_WB: Sequence[float] = (0.0, 0.0, 0.3),
                 radius: float = 0.006, period_s: float = 0.1):
        LeafSystem.__init__(self)
        self._meshcat = meshcat
        self._stage_names = tuple(stage_names)
        self._phase_names = tuple(phase_names)
        self._path = f"{path}/energy"
        self._p_EB_W = np.asarray(p_EB_W, float)
        self._default_p_WB = np.asarray(default_p_WB, float)
        self._sphere = Sphere(radius)

        self._phase = self.DeclareVectorInputPort("phase", 3)
        self._energy = self.DeclareVectorInputPort(contract.ENERGY_COMMAND, 1)
        self._stages = self.DeclareVectorInputPort("stages", max(len(self._stage_names), 1))
        self._tip = self.DeclareAbstractInputPort("cutting_tip_pose", AbstractValue.Make(RigidTransform()))

        if PHASE_SLIDER not in meshcat.GetSliderNames():
            meshcat.AddSlider(PHASE_SLIDER, 0, len(self._phase_names) - 1, 1, 0)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._show)
        self.DeclareForcedPublishEvent(self._show)

    def phase_name(self, ordinal: float) -> str:
        if not np.isfinite(ordinal):
            return "unknown"
        index = int(np.clip(round(ordinal), 0, len(self._phase_names) - 1))
        return self._phase_names[index]

    def _label(self, prefix: str, text: str) -> None:
        """Shows `prefix + text` as the one button whose name starts with `prefix`."""
        wanted = prefix + text
        names = self._meshcat.GetButtonNames()
        for name in names:
            if name.startswith(prefix) and name != wanted:
                self._meshcat.DeleteButton(name)
        if wanted not in names:
            self._meshcat.AddButton(wanted)

    def _show(self, context):
        ordinal = float(self._phase.Eval(context)[0])
        if np.isfinite(ordinal):
            self._meshcat.SetSliderValue(PHASE_SLIDER, float(np.clip(round(ordinal), 0,
                                                                     len(self._phase_names) - 1)))
        self._label(PHASE_LABEL, self.phase_name(ordinal))

        energised = bool(self._energy.Eval(context)[0] >= 0.5)
        self._label(ENERGY_LABEL, "ON" if energised else "off")
        self._meshcat.SetObject(self._path, self._sphere, ENERGY_ON_RGBA if energised else ENERGY_OFF_RGBA)
        if self._tip.HasValue(context):
            p_WB = self._tip.Eval(context).translation() + self._p_EB_W
        else:
            p_WB = self._default_p_WB
        self._meshcat.SetTransform(self._path, RigidTransform(p_WB))

        if self._stage_names and self._stages.HasValue(context):
            flags = self._stages.Eval(context)
            done = [name for name, flag in zip(self._stage_names, flags) if flag >= 0.5]
            self._label(STAGES_LABEL, ", ".join(done) if done else "none")
