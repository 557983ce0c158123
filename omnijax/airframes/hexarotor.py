"""A fully-actuated fixed-tilt hexarotor: the classic omnidirectional design without servos
(e.g. Rajappa, Ryll, Buelthoff and Franchi, ICRA 2015). Six arms at 60 deg steps from body +x;
rotor n is tilted by (-1)^n ALPHA about its arm, so its thrust axis leans tangentially, and the
rotors alternate their spin. Equal speeds then give a level hover, and the six tilted axes make
G_b (6 x 6) invertible: forces and moments are set independently, within omega >= 0.

The tilt sets what the airframe can do. The rotors cannot thrust backwards, so a hover tilted by
an angle t needs every omega_n^2 = (G_b^-1 w)_n >= 0: with ALPHA = 30 deg that holds up to t = 16
deg in every direction, with 45 deg up to 26 deg, with 55 deg up to 33 deg. Maneuver 2 hovers with
gravity 31.6 deg off the body z axis and maneuver 4 rolls by 30 deg, so 55 deg is the smallest
5 deg step that flies maneuvers 1-4 with a margin (50 deg flies them with none). The price is
thrust spent sideways: a level hover costs NPCF = 2 / (sqrt(6) cos ALPHA) = 1.42."""
import math

from ..configs import Configuration, register

ALPHA = math.radians(55.0)  # rad, tilt of each rotor about its arm
PSI = tuple(math.radians(60.0 * n) for n in range(6))  # rad, arm azimuths from body +x

HEXAROTOR = register(Configuration(
    "hexarotor", 6,
    # R_n = Rx((-1)^n ALPHA) Rz(psi_n): R_n^T e_z = Rz(psi_n)^T Rx(..)^T e_z leans along the arm's normal.
    rotations=tuple((("x", (-1) ** n * ALPHA), ("z", PSI[n])) for n in range(6)),
    n_rotors=6,
    arms=tuple((math.cos(p), math.sin(p)) for p in PSI),
    spin=tuple(float((-1) ** n) for n in range(6)),
))
