"""The paper's printed G_b matrices (section "PID-Based Controller"), typed in from the text."""
import numpy as np

KF, KM, L, E = 6e-6, 4e-7, 0.3, 0.05  # the paper's k_f, k_m, l, e


def paper_Gb(name, kf=KF, km=KM, l=L, e=E):
    """G_b of 'hedral', 'tilt' or 'tilt_hedral' as printed in the paper."""
    if name == "hedral":
        return np.array([
            [kf, kf, 0, 0, 0, 0, 0, 0],
            [0, 0, -kf, -kf, 0, 0, 0, 0],
            [0, 0, 0, 0, kf, kf, kf, kf],
            [-km, km, e * kf, e * kf, 0, 0, -l * kf, l * kf],
            [e * kf, e * kf, km, -km, -l * kf, l * kf, 0, 0],
            [0, 0, 0, 0, -km, km, -km, km]])
    if name == "tilt":
        return np.array([
            [0, 0, kf, kf, 0, 0, 0, 0],
            [-kf, -kf, 0, 0, 0, 0, 0, 0],
            [0, 0, 0, 0, kf, kf, kf, kf],
            [e * kf, e * kf, -km, km, 0, 0, -l * kf, l * kf],
            [km, -km, e * kf, e * kf, -l * kf, l * kf, 0, 0],
            [-l * kf, l * kf, l * kf, -l * kf, -km, km, -km, km]])
    left = np.array([
        [kf, kf, 0, 0, 0, 0, kf, kf],
        [0, 0, -kf, -kf, -kf, -kf, 0, 0],
        [0, 0, 0, 0, 0, 0, 0, 0],
        [-km, km, e * kf, e * kf, e * kf, e * kf, -km, km],
        [e * kf, e * kf, km, -km, km, -km, e * kf, e * kf],
        [0, 0, 0, 0, -l * kf, l * kf, l * kf, -l * kf]])
    right = np.array([
        [0, 0, 0, 0], [0, 0, 0, 0], [kf, kf, kf, kf],
        [0, 0, -l * kf, l * kf], [-l * kf, l * kf, 0, 0], [-km, km, -km, km]])
    return np.hstack([left, right])
