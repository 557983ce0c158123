"""Hover feasibility maps (issue 16, item 3): the definitions checked at known attitudes, against
the closed loop, and the command that writes the figure and the table."""
import numpy as np
import pytest

from omnijax import feasibility


def test_level_hover_is_feasible_at_unit_power():
    m = feasibility.hover_map("hedral", [0.0], [0.0])
    assert m["feasible"][0, 0]
    assert m["npcf"][0, 0] == pytest.approx(1.0, rel=1e-9), "level hover with vertical rotors: NPCF = 1"
    assert m["sigma_min"][0, 0] > 0


def test_edge_hover_feasible_for_tilt_hedral_not_for_tilt():
    """The done-when hover (10, 85) deg (yaw is irrelevant to hover): Tilt-Hedral can (the closed
    loop holds it, test_allocation_bounded), Tilt cannot within +-90 deg (its closed loop diverges)."""
    th = feasibility.hover_map("tilt_hedral", [10.0], [85.0])
    ti = feasibility.hover_map("tilt", [10.0], [85.0])
    assert th["feasible"][0, 0] and th["force_res"][0, 0] < 1e-9
    assert not ti["feasible"][0, 0] and ti["force_res"][0, 0] > 1e-2
    assert np.isnan(ti["npcf"][0, 0])
    # The figure: a bounded solution 7 % above the min-norm norm of the unbounded problem.
    assert 1.0 < th["npcf"][0, 0] < 1.2
    u = th["u"][0, 0]
    assert np.all(np.abs(u[4:]) <= np.radians(90.0) + 1e-12)


def test_upside_down_needs_wider_servo_ranges():
    """Unidirectional rotors within +-90 deg cannot thrust downwards in body axes: hovering
    upside down (roll 180 deg) is infeasible there, feasible for Tilt-Hedral with +-180 deg."""
    assert not feasibility.hover_map("tilt_hedral", [180.0], [0.0])["feasible"][0, 0]
    wide = feasibility.hover_map("tilt_hedral", [180.0], [0.0], angle_max_deg=180.0)
    assert wide["feasible"][0, 0]


def test_area_weights_and_half_tilt():
    roll, pitch, maps = feasibility.all_maps(step=30.0, configs_=("half_tilt", "tilt_hedral"))
    assert maps["tilt_hedral"]["feasible"].shape == (len(pitch), len(roll))
    a = feasibility.feasible_area(pitch, maps["tilt_hedral"]["feasible"])
    assert 0.4 < a < 0.7, a  # about the hemisphere of gravity directions with a body-z component >= 0
    assert np.all(np.nan_to_num(maps["half_tilt"]["sigma_min"]) == 0.0)  # rank 5


def test_cli_writes_png_and_markdown(tmp_path):
    assert feasibility.main(["--out", str(tmp_path), "--step", "45"]) == 0
    md = (tmp_path / "feasibility.md").read_text()
    assert "| tilt_hedral |" in md and "sigma_min" in md
    png = (tmp_path / "feasibility.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit):
        feasibility.main(["--out", str(tmp_path), "--step", "0"])
