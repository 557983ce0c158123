"""The Hedral geometry under a name of its own, ``demo_hedral``: its rollout is the same program as
hedral's (a name is not part of it), so flying it costs no compilation of its own."""
from omnijax.configs import Configuration, register

DEMO_HEDRAL = register(Configuration(
    "demo_hedral", 8,
    rotations=((("y", "beta"),), (("y", "beta"),), (("x", "beta"),), (("x", "beta"),)),
    axis_map=((1, 0, 5), (2, 0, 6), (0, -3, 7), (0, -4, 8)),
))
