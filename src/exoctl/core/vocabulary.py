"""The words every layer shares: the joints and their order, a per-joint pair."""

from __future__ import annotations

JOINTS = ("hip", "knee")  #: index 0 is the hip, 1 the knee, in every array and pair
Pair = tuple[float, float]  #: one value per joint, in JOINTS order
