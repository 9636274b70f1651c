"""sumo_cavoid: longitudinal predictive collision avoidance (Yin et al., Sensors 2022) in SUMO.

Importing the package has no side effects: SUMO is located lazily, when a simulation starts.
"""

__version__ = "0.1.0"
