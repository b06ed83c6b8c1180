"""Perception rigs: the shipped files load, and rigs that cannot see their own light are rejected."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mauv.io.config import ConfigError
from mauv.perception import rig as rig_mod
from mauv.perception.rig import load_rig


def _shipped_text(name):
    return (rig_mod._data_dir() / f"{name}.toml").read_text()


def _write(tmp_path, text, name="bad.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("name", ["r1_pipe", "r1_channel"])
def test_shipped_rigs_load_with_the_camera_frame_cones(name):
    rig = load_rig(name)
    assert rig.name == name and len(rig.cones) >= 2
    apex_c, axis_c, beta = rig.in_camera()
    # forward camera: camera z = body x, camera x = body y, camera y = body z
    np.testing.assert_allclose(rig.R_bc, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-12)
    for k, cone in enumerate(rig.cones):
        np.testing.assert_allclose(rig.R_bc @ apex_c[k] + rig.t_bc, cone.apex_b, atol=1e-12)
        np.testing.assert_allclose(rig.R_bc @ axis_c[k], cone.axis_b, atol=1e-12)
    assert rig.projectors().n_cones == len(rig.cones)


def test_pipe_rig_rings_land_where_the_geometry_says():
    """Centred in a 160 mm pipe, a coaxial cone of half-angle β from an apex at x_a lights the wall
    at x = x_a + R/tan β (contract: ~12 mm and ~74 mm ahead of the lens at x = 85 mm)."""
    rig = load_rig("r1_pipe")
    ahead = [float(c.apex_b[0]) + 0.08 / math.tan(float(c.half_angle)) - 0.085 for c in rig.cones]
    np.testing.assert_allclose(ahead, [0.0121, 0.0743], atol=5e-4)


def test_cone_outside_the_field_of_view_is_rejected(tmp_path):
    text = _shipped_text("r1_pipe").replace('axis = [1.0, 0.0, 0.0]\nhalf_angle_deg = 35.0',
                                            'axis = [-1.0, 0.0, 0.0]\nhalf_angle_deg = 35.0')
    with pytest.raises(ConfigError) as e:
        load_rig(_write(tmp_path, text))
    msg = str(e.value)
    assert "bad.toml" in msg and "projector[1]" in msg and "'far'" in msg and "field of view" in msg


def test_apex_inside_the_hull_without_an_exit_is_rejected(tmp_path):
    text = _shipped_text("r1_pipe").replace("exit_distance = 0.041", "exit_distance = 0.0")
    with pytest.raises(ConfigError) as e:
        load_rig(_write(tmp_path, text))
    msg = str(e.value)
    assert "projector[1].apex" in msg and "inside the hull" in msg and "mm" in msg


def test_camera_inside_the_hull_is_rejected(tmp_path):
    text = _shipped_text("r1_channel").replace("position = [0.085, 0.0, 0.0]", "position = [0.060, 0.0, 0.0]")
    with pytest.raises(ConfigError) as e:
        load_rig(_write(tmp_path, text))
    assert "camera.position" in str(e.value) and "inside the hull" in str(e.value)


def test_camera_on_a_light_cone_is_rejected(tmp_path):
    """A cone whose surface passes through the camera centre images as a line (no pose)."""
    # apex 40 mm behind the camera on a line at 35° from the axis through it
    d = 0.040
    apex = [0.085 - d * math.cos(math.radians(35.0)), 0.0, d * math.sin(math.radians(35.0))]
    text = _shipped_text("r1_pipe").replace("apex = [0.045, 0.0, 0.0]", f"apex = [{apex[0]}, 0.0, {apex[2]}]")
    with pytest.raises(ConfigError) as e:
        load_rig(_write(tmp_path, text))
    assert "degenerates to a line" in str(e.value)


def test_schema_errors_name_the_key(tmp_path):
    text = _shipped_text("r1_pipe").replace("half_angle_deg = 50.0", "half_angle_deg = 95.0")
    with pytest.raises(ConfigError) as e:
        load_rig(_write(tmp_path, text))
    assert "projector[0].half_angle_deg" in str(e.value) and "95" in str(e.value)
    with pytest.raises(ValueError, match="shipped rigs are"):
        load_rig("no_such_rig")
