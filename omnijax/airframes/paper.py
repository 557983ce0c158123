"""The paper's four omniorientational quadrotors (section "Coordinate Systems"): servos rotate
each propeller axis about its arm (Tilt), across it (Hedral), about a shared axis (Half-Tilt,
under-actuated: rank 5) or both (Tilt-Hedral)."""
from ..configs import Configuration, register

HEDRAL = register(Configuration(
    "hedral", 8,
    rotations=((("y", "beta"),), (("y", "beta"),), (("x", "beta"),), (("x", "beta"),)),
    axis_map=((1, 0, 5), (2, 0, 6), (0, -3, 7), (0, -4, 8)),
))
TILT = register(Configuration(
    "tilt", 8,
    rotations=((("x", "beta"),), (("x", "beta"),), (("y", "beta"),), (("y", "beta"),)),
    axis_map=((0, -1, 5), (0, -2, 6), (3, 0, 7), (4, 0, 8)),
))
HALF_TILT = register(Configuration(
    "half_tilt", 8,
    rotations=((("x", "beta"),),) * 4,
    axis_map=((0, -1, 5), (0, -2, 6), (0, -3, 7), (0, -4, 8)),
))
TILT_HEDRAL = register(Configuration(
    "tilt_hedral", 12,
    rotations=((("y", "beta"), ("x", "gamma")),) * 2 + ((("x", "beta"), ("y", "gamma")),) * 2,
    axis_map=((1, -5, 9), (2, -6, 10), (7, -3, 11), (8, -4, 12)),
))
