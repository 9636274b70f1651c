"""Physical constants and unit conversions shared by every layer (SI inside, km/h at the edges)."""

G_MPS2 = 9.81  # [m/s^2] standard gravity, rounded as the paper's mu g bound (eq. 22) uses it
KMH_PER_MPS = 3.6  # [km/h per m/s]


def kmh_to_mps(speed_kmh: float) -> float:
    return speed_kmh / KMH_PER_MPS


def mps_to_kmh(speed_mps: float) -> float:
    return speed_mps * KMH_PER_MPS
