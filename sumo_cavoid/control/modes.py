"""The controller's operating modes, shared by the planner, the actuation and the logs."""

from enum import IntEnum


class Mode(IntEnum):
    """What the planner decided this step (logged as the ``mode`` column by name)."""

    CRUISE = 0  # no target: speed control toward the set speed v_des
    FOLLOW = 1  # a target: the objective of eqs. 15-19 under the constraints of eqs. 20-22
    RISK = 2  # no feasible acceleration keeps s_i >= d_s: full braking (paper Fig. 11)
