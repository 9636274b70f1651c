"""The planner's parameters (the scenario's ``[controller]`` keys), apart from the planner itself so
that a scenario can be validated without importing the compiled solver (and so Numba)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from sumo_cavoid.common.config import non_negative, positive, within


@dataclass(frozen=True)
class PlannerParams:
    """Planner parameters; field names are the scenario's ``[controller]`` TOML keys.

    Defaults are the paper's where it gives a value (eqs. 1-4: ``d0``, ``k``, ``d_max``,
    ``d_min``; eq. 9: horizon and step), the weights of docs/method.md section 4 (``k_v``,
    ``k_s``, ``d_s``, ``v_eps``) and a product's choices where the paper's setting is not what
    a driver expects of an ACC (``v_max_factor``, ``comfort``, ``gap_recovery_s``,
    ``leader_model``); the paper's scenario files name the paper's values for these
    (docs/reproduction.md section 1).
    """

    t_h_s: float = 2.0  # time headway (eq. 1), allowed 1.2-3 s
    d0_m: float = 5.0  # standstill distance (eq. 1), allowed 2-5 m
    k_buffer_s: float = 0.375  # the paper's k: weight of the range rate in d_des (eq. 3)
    d_max_m: float = 100.0  # saturation of d_des (eq. 4)
    d_min_m: float = 5.0
    horizon_s: float = 10.0  # prediction horizon T (eq. 9)
    dt_s: float = 0.1  # prediction step dt (eq. 9)
    k_v: float = 1.0  # speed-cost weight (eq. 15)
    k_s: float = 1.0  # distance-cost weight (eq. 18)
    # where S_j (eq. 17) is centred (docs/method.md section 4): "d_des" per vehicle, so that
    # steady following sits at d_des; "s_min" at s_min_m, fixed
    sigmoid_centre: Literal["d_des", "s_min"] = "d_des"
    s_min_m: float = 15.0  # centre of S_j with sigmoid_centre = "s_min"
    gap_recovery_s: float = 6.0  # a gap short of d_des is planned back over this (0: at once)
    d_s_m: float = 5.0  # smallest predicted gap allowed (eq. 20)
    v_eps_mps: float = 0.5  # J1 uses 1 / max(v, v_eps)^2: no singularity at standstill
    v_max_factor: float = 1.0  # v_max = factor * v_des (eq. 21; the paper's is 1.1)
    leader_model: Literal["constant_speed", "constant_accel"] = "constant_accel"
    comfort: Literal["none", "iso15622"] = "iso15622"
    cruise_gain_per_s: float = 0.5  # cruise (no target): a = gain * (v_des - v), ISO-limited
    standstill_hold: bool = True  # a stopped ego stays stopped behind a standing target

    def problems(self) -> list[tuple[str, str]]:
        """Range checks, as ``(field, message)`` pairs (empty when all is well)."""
        out = positive(
            self, "d_min_m", "horizon_s", "dt_s", "v_eps_mps", "cruise_gain_per_s"
        ) + non_negative(self, "k_buffer_s", "k_v", "k_s", "s_min_m", "d_s_m", "gap_recovery_s")
        out += within(self, "t_h_s", 1.2, 3.0) + within(self, "d0_m", 2.0, 5.0)
        out += within(self, "v_max_factor", 1.0, 2.0)
        if not self.d_max_m >= self.d_min_m:
            out.append(("d_max_m", f"must be >= d_min_m ({self.d_min_m!r}), got {self.d_max_m!r}"))
        if self.k_v == 0 and self.k_s == 0:
            out.append(("k_v", "k_v and k_s must not both be 0"))
        if self.horizon_s > 0 and self.dt_s > 0:
            steps = self.horizon_s / self.dt_s
            if not (1 <= round(steps) <= 10_000 and abs(steps - round(steps)) < 1e-9 * steps):
                out.append(("horizon_s", "must be a whole number (1-10000) of dt_s steps"))
        return out
