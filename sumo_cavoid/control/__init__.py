"""The control core: the paper's method in NumPy (Numba for the solver), vectorised over vehicles.

No SUMO, no file I/O beyond the package's own calibration tables, no pandas; it imports only
``sumo_cavoid.common`` (docs/design.md section 2).
"""

from sumo_cavoid.common import jitcache

jitcache.install()
