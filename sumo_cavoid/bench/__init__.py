"""``sumo-cavoid bench``: the controller, the solver and the closed loop against SUMO's own models."""
