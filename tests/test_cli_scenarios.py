"""The mauv command and scenario files, as a user runs them (typer's CliRunner, tmp folders)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from mauv.cli import app
from mauv.io.config import ConfigError
from mauv.sim import scenario as scenarios
from mauv.sim.log import read_parquet

runner = CliRunner()

SHORT = """
[scenario]
name = "short"
design = "r1"
duration_s = 1.0
log_rate_hz = 50.0
advance_effect = "both"

[[scenario.schedule]]
t_s = 0.2
command = { surge = 0.5 }
"""


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_sim_writes_a_complete_run_folder(tmp_path):
    scenario = write(tmp_path, "short.toml", SHORT)
    result = runner.invoke(app, ["sim", str(scenario), "--out", str(tmp_path / "runs")])
    assert result.exit_code == 0, result.output
    (folder,) = (tmp_path / "runs").iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert set(summary["variants"]) == {"advance", "nominal"}
    for name in ("pose", "velocity", "rotors", "thrust", "battery"):
        assert (folder / "figures" / f"{name}.png").stat().st_size > 10_000
    log = read_parquet(folder / "log_advance.parquet")
    assert np.allclose(np.diff(log["time"]), 0.02)
    assert {"plant.position.n", "plant.velocity.u", "plant.rotor_speed.0", "plant.battery_voltage"} <= set(log)
    # the surge command drives the vehicle forward; the nominal (no advance loss) one is faster
    speeds = {v: s["max_surge_m_s"] for v, s in summary["variants"].items()}
    assert 0 < speeds["advance"] < speeds["nominal"]


def test_same_seed_same_log(tmp_path):
    scenario = scenarios.load_scenario(write(tmp_path, "short.toml", SHORT))
    a, b = scenarios.run(scenario, seed=3), scenarios.run(scenario, seed=3)
    for variant in a:
        for name in a[variant].signals:
            np.testing.assert_array_equal(a[variant].signals[name], b[variant].signals[name])


def test_csv_throttle_table(tmp_path):
    table = write(tmp_path, "table.csv", "t_s,throttle_0,throttle_1,throttle_2,throttle_3\n0,0,0,0,0\n0.5,0.3,0.3,0.3,0.3\n")
    scenario = scenarios.load_scenario(table)
    assert scenario.spec.duration_s == pytest.approx(1.5)
    result = scenarios.run(scenario)["advance"]
    throttle = result.signals["plant.throttle"]
    t = result.time
    np.testing.assert_allclose(throttle[t < 0.5], 0.0)
    np.testing.assert_allclose(throttle[t > 0.51], 0.3)


@pytest.mark.parametrize(
    "text,needle",
    [
        (SHORT.replace("duration_s = 1.0", "duration_s = -1.0"), "scenario.duration_s: got -1.0"),
        (SHORT.replace('name = "short"', 'name = "short"\ncolour = "red"'), "scenario.colour"),
        (SHORT.replace("surge = 0.5", "surge = 1.5"), "scenario.schedule[0].command.surge: got 1.5"),
        (SHORT.replace("command = { surge = 0.5 }", "throttle = [0.1, 0.1]"), "scenario.schedule[0].throttle"),
        (SHORT.replace('design = "r1"', 'design = "r9"'), "r1, r2"),
        (SHORT.replace("log_rate_hz = 50.0", "log_rate_hz = 300.0"), "scenario.log_rate_hz: got 300.0"),
    ],
)
def test_bad_scenarios_name_file_key_and_value(tmp_path, text, needle):
    path = write(tmp_path, "bad.toml", text)
    with pytest.raises(ConfigError) as err:
        scenarios.load_scenario(path)
    assert needle in str(err.value)
    if "r9" not in text:
        assert str(path) in str(err.value)


def test_bad_csv_names_the_line(tmp_path):
    table = write(tmp_path, "bad.csv", "t_s,surge,roll,pitch,yaw\n0,0,0,0,0\n1,fast,0,0,0\n")
    with pytest.raises(ConfigError, match="line 3"):
        scenarios.load_scenario(table)


def test_cli_reports_config_errors_without_traceback(tmp_path):
    result = runner.invoke(app, ["sim", "nosuchscenario"])
    assert result.exit_code == 2
    assert "unknown scenario 'nosuchscenario'" in result.output and "step" in result.output
    assert "Traceback" not in result.output


def test_design_commands():
    listed = runner.invoke(app, ["design", "list"])
    assert listed.exit_code == 0 and "r1" in listed.output and "r2" in listed.output
    shown = runner.invoke(app, ["design", "show", "r1", "--json"])
    assert shown.exit_code == 0
    data = json.loads(shown.output)
    assert data["mass_kg"] * data["fluid"]["gravity_m_s2"] == pytest.approx(data["weight_n"])
    assert data["neutral_within_1_percent"] and data["envelope"]["fits_pipe"]
    human = runner.invoke(app, ["design", "show", "r2"])
    assert human.exit_code == 0
    for heading in ("Mass budget", "M_A, added mass", "Damping", "Bollard", "Battery", "1 − 0.85|J| − 0.5J²"):
        assert heading in human.output
    unknown = runner.invoke(app, ["design", "show", "r7"])
    assert unknown.exit_code == 2 and "r1, r2" in unknown.output


def test_every_subcommand_has_help():
    for args in (["--help"], ["sim", "--help"], ["design", "--help"], ["design", "show", "--help"], ["bench", "plant", "--help"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0 and "Usage" in result.output


def test_divergence_stops_with_a_message_and_keeps_the_log(tmp_path):
    """A rotor lag far below the 1 ms step makes explicit RK4 blow up: the run must stop, say
    when, in which block and with what state, and still write the log up to that point."""
    from importlib import resources

    r1 = (resources.files("mauv") / "data" / "designs" / "r1.toml").read_text()
    stiff = r1.replace("time_constant_s = 0.03 ", "time_constant_s = 0.0001 ")
    assert stiff != r1
    design = write(tmp_path, "stiff.toml", stiff)
    scenario = write(tmp_path, "s.toml", SHORT.replace('design = "r1"', f'design = "{design}"').replace('"both"', '"on"'))
    result = runner.invoke(app, ["sim", str(scenario), "--out", str(tmp_path / "runs")])
    assert result.exit_code == 3, result.output
    assert "diverged at t = 0.2" in result.output and "'plant'" in result.output and "rotor_speed" in result.output
    (folder,) = (tmp_path / "runs").iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["variants"]["advance"]["status"] == "diverged"
    log = read_parquet(folder / "log.parquet")
    assert 0 < log["time"][-1] < 0.21 and np.all(np.isfinite(log["plant.rotor_speed.0"]))


def test_sim_attitude_step_flies_the_sitl_loop_and_writes_figures(tmp_path):
    """`mauv sim attitude-step`: the Fig. 9.8 ramp-step in SITL, figures + metrics in the run folder.

    With the calibrated IMU the segmented controller must meet issue 4's ramp-step targets
    (settling within 2° in ≤ 1.5 s, overshoot ≤ 5 %), measured on the true attitude."""
    result = runner.invoke(app, ["sim", "attitude-step", "--imu-calibrated", "--out", str(tmp_path / "runs")])
    assert result.exit_code == 0, result.output
    (folder,) = (tmp_path / "runs").iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["controller"] == "segmented"
    assert {p.split("/")[-1] for p in summary["figures"]} >= {"attitude.png", "rates.png", "rotors.png"}
    assert all((folder / p).stat().st_size > 10_000 for p in summary["figures"])
    m = summary["metrics"]
    assert m["settle_s"] is not None and m["settle_s"] <= 1.5
    assert m["overshoot_pct"] <= 5.0
    log = read_parquet(folder / "log.parquet")
    assert any(c.startswith("guidance.attitude_setpoint") for c in log) and any(c.startswith("ekf.attitude") for c in log)


def test_sim_closed_loop_rejects_an_unknown_controller(tmp_path):
    result = runner.invoke(app, ["sim", "attitude-step", "--controller", "bogus", "--out", str(tmp_path)])
    assert result.exit_code != 0
    assert "bogus" in result.output and "segmented" in result.output
