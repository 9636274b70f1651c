"""The TraCI variable ids this package subscribes to (values of ``traci.constants``).

Kept here because importing the ``traci`` package has a side effect (it appends to ``sys.path``),
and importing ``sumo_cavoid`` must have none; ``tests/test_sim.py`` checks these against
``traci.constants`` so they cannot drift.
"""

VAR_SPEED = 0x40
VAR_POSITION = 0x42
VAR_ANGLE = 0x43
VAR_LENGTH = 0x44
VAR_MINGAP = 0x4C
VAR_WIDTH = 0x4D
VAR_LANE_ID = 0x51
VAR_LANE_INDEX = 0x52
VAR_LANEPOSITION = 0x56
VAR_LEADER = 0x68
VAR_ACCELERATION = 0x72
VAR_ALLOWED_SPEED = 0xB7
