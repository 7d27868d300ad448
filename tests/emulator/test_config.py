"""Must show: bad configuration fails at start with an error naming the key; the packaged
defaults and the deploy example are the documented defaults. (The exact messages of malformed
files: tests/test_config_errors.py.)"""

from __future__ import annotations

import importlib.resources
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from drone_emulator.config import (
    EmulatorConfig,
    LinkSection,
    ModesSection,
    VehicleSection,
    default_toml_path,
    defaults,
)
from mambo.errors import ConfigError
from mambo.vehicle.params import NOMINAL, VehicleParams

ROOT = Path(__file__).resolve().parents[2]


def test_deploy_toml_is_the_default():
    # the documented example lists every key with its default: no intended difference
    assert EmulatorConfig.from_toml(default_toml_path()) == EmulatorConfig()


def test_packaged_defaults_are_the_default():
    assert importlib.resources.files("drone_emulator").joinpath("defaults.toml").is_file()
    assert defaults() == EmulatorConfig()
    assert isinstance(EmulatorConfig().vehicle, VehicleParams) and EmulatorConfig().vehicle == NOMINAL


def test_cli_defaults_from_any_directory(tmp_path):
    """Without --config the CLI reads the packaged defaults, not deploy/ of the cwd."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "drone_emulator", "check"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert '"t_level": 0.5' in r.stdout and '"crash_tilt": 1.0471975511965976' in r.stdout


@pytest.mark.parametrize("build,key", [
    (lambda: ModesSection(t_level=500), "t_level"),
    (lambda: LinkSection(period=30), "period"),
    (lambda: EmulatorConfig(seed=1.5), "seed"),
    (lambda: EmulatorConfig(vehicle={"m": -1.0}), "vehicle.m"),
    (lambda: VehicleSection(T_max=0.1), "T_max"),
    (lambda: EmulatorConfig().replace(modes=ModesSection(takeoff_altitude=2.9),
                                      plant={"z_max": 2.0}), "modes.takeoff_altitude"),
    (lambda: EmulatorConfig().modes.replace(t_lvel=1.0), "t_lvel"),
    (lambda: EmulatorConfig().with_overrides(link={"profile": "carrier-pigeon"}), "link.profile"),
])
def test_python_construction_and_replace_validate(build, key):
    with pytest.raises(ConfigError) as ei:
        build()
    assert ei.value.key == key, str(ei.value)


@pytest.mark.parametrize("data,key", [
    ({"bogus": 1}, "bogus"),
    ({"sensors": {"ultrasound": {"rang": 3}}}, "sensors.ultrasound.rang"),
    ({"vehicle": {"mass": 0.07}}, "vehicle.mass"),
    ({"vehicle": {"m": -0.063}}, "vehicle.m"),
    ({"vehicle": {"m": "63 s"}}, "vehicle.m"),
    ({"sensors": {"ultrasound": {"rate": 0}}}, "sensors.ultrasound.rate"),
    ({"mocap": {"rate": "0 Hz"}}, "mocap.rate"),
    ({"mocap": {"rate": "120 m"}}, "mocap.rate"),
    ({"modes": {"t_level": "2 m"}}, "modes.t_level"),
    ({"modes": {"t_level": 500}}, "modes.t_level"),
    ({"modes": {"t_land": -1}}, "modes.t_land"),
    ({"plant": {"crash_tilt": "400 deg"}}, "plant.crash_tilt"),
    ({"plant": {"dt": "5 ms"}}, "plant.dt"),
    ({"plant": {"x_range": [2, -2]}}, "plant.x_range"),
    ({"sensors": {"ultrasound": {"dropout_prob": 1.5}}}, "sensors.ultrasound.dropout_prob"),
    ({"sensors": {"gyro": {"temp_coeff": [0, 0]}}}, "sensors.gyro.temp_coeff"),
    ({"sensors": {"accel": {"noise_std": "abc"}}}, "sensors.accel.noise_std"),
    ({"sensors": {"enabled": "yes"}}, "sensors.enabled"),
    ({"uncertainty": {"mass_scale": 0}}, "uncertainty.mass_scale"),
    ({"wind": {"mean": [1, 2, math.inf]}}, "wind.mean[2]"),
    ({"link": {"profile": "carrier-pigeon"}}, "link.profile"),
    ({"estimator": {"design": "magic"}}, "estimator.design"),
    ({"drone": {"id": "a b"}}, "drone.id"),
    ({"drone": {"key": "zz"}}, "drone.key"),
    ({"seed": -1}, "seed"),
    ({"plant": "fast"}, "plant"),
])
def test_bad_config_names_the_key(data, key):
    with pytest.raises(ConfigError) as ei:
        EmulatorConfig.from_dict(data)
    assert ei.value.key == key, str(ei.value)
    assert str(ei.value).startswith(key)


def test_units_are_converted():
    c = EmulatorConfig.from_dict({"modes": {"t_level": "500 ms"}, "plant": {"crash_tilt": "45 deg"},
                                  "vehicle": {"m": "70 g"}, "sensors": {"flow": {"outlier_prob": "2 %"}},
                                  "link": {"tau": "120 ms", "period": "30 ms"},
                                  "mocap": {"rate": "0.12 kHz"}, "wind": {"mean": ["10 cm/s", 0, 0]}})
    assert c.modes.t_level == 0.5
    assert math.isclose(c.plant.crash_tilt, math.pi / 4)
    assert math.isclose(c.vehicle.m, 0.07) and isinstance(c.vehicle, VehicleParams)
    assert math.isclose(c.sensors.flow.outlier_prob, 0.02)
    assert math.isclose(c.link.tau, 0.12) and math.isclose(c.link.period, 0.03)
    assert math.isclose(c.mocap.rate, 120.0) and c.wind.mean == (0.1, 0.0, 0.0)
    assert type(c.wind.mean[1]) is float


def test_toml_file_errors(tmp_path):
    p = tmp_path / "e.toml"
    p.write_text("[modes]\nt_level = 0.5\nt_lnad = 2.0\n")
    with pytest.raises(ConfigError) as ei:
        EmulatorConfig.from_toml(p)
    assert ei.value.key == "modes.t_lnad"
    p.write_text("[modes\n")
    with pytest.raises(ConfigError):
        EmulatorConfig.from_toml(p)
    with pytest.raises(ConfigError):
        EmulatorConfig.from_toml(tmp_path / "missing.toml")


def test_cli_fails_at_start_naming_the_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[vehicle]\nm = -1.0\n")
    r = subprocess.run([sys.executable, "-m", "drone_emulator", "run", "--config", str(p)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "vehicle.m" in r.stderr
    r = subprocess.run([sys.executable, "-m", "drone_emulator", "check", "--config", str(default_toml_path())],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and '"t_level": 0.5' in r.stdout
