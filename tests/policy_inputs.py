"""The PolicySystem's inputs fixed to one still observation, shared by the policy tests."""

import types

import numpy as np
from pydrake.common.value import AbstractValue

from lapdrake.contract import TimestampedImage


def fix_policy_inputs(system, context, t: float = 0.0, frame_index: int = 0):
    """Fixes `system`'s (a PolicySystem, or a diagram exporting its inputs) observation, endoscope image
    and phase in `context`: a zero observation history, a grey frame stamped `t`, mid-lift phase."""
    history = np.zeros((2, 8))
    system.GetInputPort("observation").FixValue(context, AbstractValue.Make(
        types.SimpleNamespace(time_s=t, obs=history[-1], history=history, valid=True)))
    system.GetInputPort("endoscope_image").FixValue(context, AbstractValue.Make(
        TimestampedImage(capture_time_s=t, rgb=np.full((192, 320, 3), 90, np.uint8), frame_index=frame_index)))
    system.GetInputPort("phase").FixValue(context, np.array([1.0, 0.5, 0.2]))
