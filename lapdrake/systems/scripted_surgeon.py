"""ScriptedSurgeon: a virtual surgeon driving the same command path a policy will use."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from lapdrake.contract import ARMS
from lapdrake.geometry import trocar_from_tip_position
from lapdrake.phases import phase_channels
from lapdrake.surgeon_plan import SurgeonPlan


class ScriptedSurgeon(LeafSystem):
    """Grasp approach → lift → cut approach → cut, in trocar coordinates, from a seeded SurgeonPlan.

    .. pydrake_system::

        name: ScriptedSurgeon
        output_ports:
        - left_trocar_target
        - right_trocar_target
        - left_jaw_command
        - right_jaw_command
        - energy_request
        - phase

    `{arm}_trocar_target` is [roll, depression, heading, depth] for the RCM controller; jaw commands are
    apertures 0..1; `energy_request` is a request (the EnergyInterlock decides); `phase` is the
    simulator-oracle [ordinal, fraction, time_to_boundary] of the plan (lapdrake.phases). Every output is
    a pure function of time (the plan is fixed for the episode), so the system has no state.
    """

    def __init__(self, plan: SurgeonPlan):
        super().__init__()
        self._plan = plan
        time_only = {self.time_ticket()}
        for arm in ARMS:
            self.DeclareVectorOutputPort(f"{arm}_trocar_target", 4,
                                         lambda c, o, arm=arm: self._trocar(c, o, arm),
                                         prerequisites_of_calc=time_only)
        for arm in ARMS:
            self.DeclareVectorOutputPort(f"{arm}_jaw_command", 1,
                                         lambda c, o, arm=arm: o.SetAtIndex(0, self._plan.sample(arm, c.get_time())[2]),
                                         prerequisites_of_calc=time_only)
        self.DeclareVectorOutputPort("energy_request", 1,
                                     lambda c, o: o.SetAtIndex(0, self._plan.energy_request(c.get_time())),
                                     prerequisites_of_calc=time_only)
        self.DeclareVectorOutputPort("phase", 3, self._phase, prerequisites_of_calc=time_only)

    @property
    def plan(self) -> SurgeonPlan:
        return self._plan

    def _trocar(self, context, output: BasicVector, arm: str):
        p, roll, _ = self._plan.sample(arm, context.get_time())
        output.SetFromVector(trocar_from_tip_position(self._plan.trocars[arm], p, roll).as_array())

    def _phase(self, context, output: BasicVector):
        phase, fraction, ttb = phase_channels(context.get_time(), self._plan.phase_boundaries_s)
        output.SetFromVector([float(phase[0]), float(fraction[0]), float(ttb[0])])
