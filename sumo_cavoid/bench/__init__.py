"""``sumo-cavoid bench``: the controller, the solver and the closed loop against SUMO's models.

:func:`sumo_cavoid.bench.runner.run_bench` runs it all (docs/performance.md section 1).
"""
