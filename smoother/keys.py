"""Graph keys of both models, named once.

``X(k)``: the keyframe state (``Rot3`` in the attitude model, ``Pose3`` in the
navigation model); ``V(k)``: NED velocity (navigation model); ``B(i)``: gyro
bias (a 3-vector; ``imuBias.ConstantBias`` in the navigation model);
`HARD_IRON`: residual hard iron [uT] (3-vector, body frame); `FIELD`: the field
(horizontal, down) [uT] (2-vector).
"""

from __future__ import annotations

from gtsam.symbol_shorthand import B, F, H, V, X

HARD_IRON = H(0)
FIELD = F(0)

__all__ = ["FIELD", "HARD_IRON", "B", "V", "X"]
