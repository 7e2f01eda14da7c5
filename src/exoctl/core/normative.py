"""Normative sagittal hip and knee angles of healthy adults walking at natural cadence, and the
published relations that carry them to other walking speeds and body heights.

The angles: D. A. Winter, *The Biomechanics and Motor Control of Human Gait: Normal, Elderly
and Pathological*, 2nd ed., University of Waterloo Press, 1991 — the natural-cadence ensemble
(mean and one standard deviation across subjects, every 2 % of the stride from heel strike),
as digitised in BioMAC-Sim-Toolbox (github.com/mad-lab-fau/BioMAC-Sim-Toolbox,
data/Walking/Winter_normal.mat, Apache-2.0; its `dataStruct.variables` table, the right leg's
`hip_flexion_r` and `knee_angle_r`, stride `dur` and `speed`). Flexion is positive here; the
file's knee angle is OpenSim's (flexion negative) and is negated. Degrees, to 0.01.

The speed relation: Grieve & Gear (1966), "The relationships between length of stride, step
frequency, time of swing and speed of walking for children and adults", Ergonomics 9(5),
379-399: the adults' step frequency follows a log-log law, f ∝ v^0.58 (so step length ∝ v^0.42),
here anchored at the source's own stride (1.1396 s at 1.325 m/s). Stature enters through
Hof's dimensionless gait (A. L. Hof, "Scaling gait data to body size", Gait & Posture 4 (1996)
222-223): frequency scales with √(g/L), speed with √(g·L), L the leg length ∝ body height; the
reference body height is the one the digitised file records (1.62 m).
"""

from __future__ import annotations

import math

SOURCE = "Winter (1991), natural cadence: BioMAC-Sim-Toolbox data/Walking/Winter_normal.mat"
PERCENT = tuple(2.0 * k for k in range(50))  # % of the stride from heel strike: 0, 2, ..., 98

HIP_MEAN_DEG = (
    19.33, 18.92, 18.45, 17.94, 17.30, 16.40, 15.18, 13.67, 11.97, 10.21,
    8.48, 6.74, 4.94, 3.13, 1.42, -0.13, -1.54, -2.87, -4.12, -5.30,
    -6.40, -7.43, -8.39, -9.27, -10.02, -10.61, -10.95, -10.91, -10.31, -9.00,
    -6.95, -4.25, -1.05, 2.42, 5.93, 9.22, 12.11, 14.55, 16.53, 18.13,
    19.45, 20.54, 21.38, 21.84, 21.87, 21.50, 20.84, 20.09, 19.50, 19.18,
)  # fmt: skip
HIP_SD_DEG = (
    5.64, 5.79, 5.77, 5.64, 5.56, 5.63, 5.81, 5.94, 5.90, 5.73,
    5.57, 5.47, 5.38, 5.36, 5.51, 5.75, 5.96, 6.14, 6.34, 6.58,
    6.86, 7.14, 7.40, 7.68, 7.97, 8.25, 8.51, 8.71, 8.81, 8.72,
    8.39, 7.84, 7.17, 6.47, 5.80, 5.22, 4.75, 4.44, 4.35, 4.43,
    4.59, 4.76, 4.84, 4.83, 4.75, 4.68, 4.72, 4.84, 5.02, 5.23,
)  # fmt: skip
KNEE_MEAN_DEG = (
    3.97, 7.00, 10.52, 14.12, 17.38, 19.84, 21.27, 21.67, 21.22, 20.20,
    18.86, 17.35, 15.73, 14.08, 12.50, 11.09, 9.91, 8.97, 8.28, 7.86,
    7.72, 7.94, 8.60, 9.76, 11.50, 13.86, 16.97, 20.96, 26.00, 32.03,
    38.74, 45.60, 52.05, 57.54, 61.66, 64.12, 64.86, 63.95, 61.59, 57.97,
    53.27, 47.58, 40.94, 33.46, 25.38, 17.27, 9.94, 4.31, 1.12, 0.54,
)  # fmt: skip
KNEE_SD_DEG = (
    4.19, 4.58, 4.79, 4.98, 5.11, 5.12, 5.17, 5.34, 5.61, 5.85,
    5.95, 5.85, 5.57, 5.18, 4.84, 4.69, 4.64, 4.66, 4.74, 4.86,
    4.95, 4.98, 4.97, 4.96, 4.97, 5.05, 5.22, 5.49, 5.86, 6.20,
    6.30, 6.05, 5.53, 4.99, 4.75, 4.93, 5.41, 5.99, 6.51, 6.93,
    7.22, 7.42, 7.55, 7.54, 7.29, 6.69, 5.73, 4.54, 3.55, 3.28,
)  # fmt: skip
STRIDE_S = 1.1396  # the source's mean stride time (SD 0.05 s)
SPEED_MPS = 1.325  # the source's mean walking speed
BODY_HEIGHT_M = 1.62  # the body height the digitised file records with it
STEP_FREQUENCY_EXPONENT = 0.58  # Grieve & Gear (1966): f ∝ v^0.58 for adults
WALKING_SPEED_KMH = (0.5, 4.0)  # a gait trainer's range (1-3 km/h typical): the config's bounds
GRAVITY_MPS2 = 9.81


def _speed_hat(speed_kmh: float, body_height_m: float) -> float:
    """v̂ = v/√(g·L) against the source's (L ∝ body height): 1.0 is the source's own gait."""
    if not (math.isfinite(speed_kmh) and speed_kmh > 0.0 and math.isfinite(body_height_m) and body_height_m > 0.0):
        raise ValueError(f"walking speed and body height must be finite and positive: {speed_kmh!r}, {body_height_m!r}")
    return (speed_kmh / 3.6 / SPEED_MPS) * math.sqrt(BODY_HEIGHT_M / body_height_m)


def stride_time_s(speed_kmh: float, body_height_m: float) -> float:
    """The stride time of an adult of `body_height_m` walking at `speed_kmh`: Grieve & Gear's law
    in Hof's dimensionless form, f̂ = c·v̂^0.58 with f̂ = f·√(L/g), anchored at the source's
    stride (so f ∝ v^0.58·L^-0.79)."""
    f_hat_ratio = _speed_hat(speed_kmh, body_height_m) ** STEP_FREQUENCY_EXPONENT
    return STRIDE_S * math.sqrt(body_height_m / BODY_HEIGHT_M) / f_hat_ratio


def stride_length_m(speed_kmh: float, body_height_m: float) -> float:
    """The stride length that speed and stride time make: v·T (∝ v^0.42·L^0.79)."""
    return speed_kmh / 3.6 * stride_time_s(speed_kmh, body_height_m)


def excursion_factor(speed_kmh: float, body_height_m: float) -> float:
    """How far the joints swing about their mean against the source's: as the dimensionless
    stride length ŝ = s/L ∝ v̂^0.42 (a leg's sagittal excursion sets its step, small angles;
    the same v̂, the same angles, by Hof's scaling)."""
    return _speed_hat(speed_kmh, body_height_m) ** (1.0 - STEP_FREQUENCY_EXPONENT)
