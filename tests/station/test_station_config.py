"""Ground-station configuration: typed models validated on construction and by replace, the
packaged defaults, the deploy example, and the one drone-id rule shared with the emulator and
the key space. (The exact messages of malformed files: tests/test_config_errors.py.)"""

from __future__ import annotations

import importlib.resources
import math
from pathlib import Path

import pytest

from drone_emulator.config import EmulatorConfig
from groundstation.config import (
    DroneConfig,
    HealthConfig,
    StationConfig,
    Volume,
    defaults,
    fsp_params,
    load,
)
from mambo.errors import ConfigError
from protocol.auth import ANGLE_MAX
from protocol.auth_keys import default_key_file, resolve_drone_key
from protocol.ids import DRONE_ID_RULE, check_drone_id
from protocol.keys import KeySpace

ROOT = Path(__file__).resolve().parents[2]


def test_packaged_defaults_and_deploy_example_are_the_python_defaults():
    res = importlib.resources.files("groundstation").joinpath("defaults.toml")
    assert res.is_file()
    assert defaults() == StationConfig() == load(None)
    # the documented example lists every key with its default: no intended difference
    assert StationConfig.from_toml(ROOT / "deploy" / "groundstation.toml") == StationConfig()


def test_defaults_unchanged():
    c = StationConfig()
    assert (c.period, c.spin, c.telemetry_every, c.listen, c.connect) == (
        0.03, 0.0015, 1, ("tcp/127.0.0.1:7447",), ())
    d = c.drones["1"]
    assert (d.id, d.n_tau, d.fsp, d.alpha, d.tilt_max, d.z_r, d.volume) == (
        "1", 4, None, None, 0.1, 1.0, Volume(x=(-2.0, 2.0), y=(-2.0, 2.0), z=(0.2, 2.0)))
    assert c.health == HealthConfig() and c.health.tau_tolerance_ms == 15.0
    assert fsp_params(d) == (4, 0.7)


@pytest.mark.parametrize("build,key", [
    (lambda: DroneConfig(tilt_max=5), "tilt_max"),
    (lambda: DroneConfig(fsp=0), "fsp"),
    (lambda: DroneConfig(alpha=True), "alpha"),
    (lambda: DroneConfig(n_tau=4.0), "n_tau"),
    (lambda: DroneConfig(id="a/b"), "id"),
    (lambda: Volume(x=(1.0, -1.0)), "x"),
    (lambda: HealthConfig(loss_max=2), "loss_max"),
    (lambda: StationConfig(period=30), "station.period"),
    (lambda: StationConfig(perod=0.03), "station.perod"),
    (lambda: StationConfig(drones={}), "drones"),
    (lambda: StationConfig(drones={"a": DroneConfig(id="b")}), "drones.a.id"),
    (lambda: DroneConfig().replace(n_tau=-1), "n_tau"),
    (lambda: DroneConfig().replace(tilt_mx=0.1), "tilt_mx"),
    (lambda: StationConfig().replace(period=30), "station.period"),
    (lambda: StationConfig().replace(spin=0.05), "station.spin"),
    (lambda: StationConfig().with_endpoints(["tcp/127.0.0.1:7447", 3]), "station.listen[1]"),
])
def test_python_construction_and_replace_validate(build, key):
    with pytest.raises(ConfigError) as ei:
        build()
    assert ei.value.key == key, str(ei.value)
    assert "\n" not in str(ei.value)


def test_typed_values_and_unit_strings():
    c = StationConfig.from_dict({"station": {"period": "30 ms", "spin": "1.5 ms"},
                                 "health": {"latency_max_ms": "0.1 s"},
                                 "drones": {"a": {"tilt_max": "5 deg", "z_r": 1,
                                                  "volume": {"x": [-1, 1]}}}})
    assert c.period == 0.03 and abs(c.spin - 0.0015) < 1e-15
    assert c.health.latency_max_ms == 100.0
    d = c.drones["a"]
    assert d.id == "a" and abs(d.tilt_max - 0.0872664626) < 1e-9
    assert type(d.z_r) is float and d.volume.x == (-1.0, 1.0) and type(d.volume.x[0]) is float
    assert StationConfig.from_dict({"station": {"listen": "tcp/0.0.0.0:7447"}}).listen == (
        "tcp/0.0.0.0:7447",)


def test_key_file_relative_to_the_config_file(tmp_path):
    p = tmp_path / "gs.toml"
    p.write_text('[drones.1]\nkey_file = "k.hex"\n[drones.2]\nkey_file = "/abs/k.hex"\n')
    c = StationConfig.from_toml(p)
    assert c.drones["1"].key_file == str(tmp_path / "k.hex")
    assert c.drones["2"].key_file == "/abs/k.hex"


def test_frozen():
    c = DroneConfig()
    with pytest.raises(Exception, match="frozen"):
        c.n_tau = 8  # type: ignore[misc]
    assert c.replace(n_tau=8).n_tau == 8 and c.n_tau == 4


def test_config_attributes_are_plain_fields():
    """Read in the 30 ms loop: plain instance attributes, nothing recomputed on access."""
    c = DroneConfig()
    for name in DroneConfig.model_fields:
        assert not isinstance(getattr(DroneConfig, name, None), property)
        assert name in vars(c)


GOOD = ["1", "a-b_C9", "x" * 32]
BAD = ["", "a/b", "a b", "..", "ü" * 40, "x" * 33, "mambo/1/cmd"]


@pytest.mark.parametrize("did", GOOD)
def test_one_drone_id_rule_accepts(did, tmp_path):
    assert check_drone_id(did) == did
    assert StationConfig.from_dict({"drones": {did: {}}}).drones[did].id == did
    assert EmulatorConfig.from_dict({"drone": {"id": did}}).drone.id == did
    assert KeySpace(did).cmd == f"mambo/{did}/cmd"
    assert default_key_file(did, {"MAMBO_KEY_DIR": str(tmp_path)}).parent == tmp_path


@pytest.mark.parametrize("did", BAD)
def test_one_drone_id_rule_refuses_everywhere_with_one_message(did, tmp_path):
    expected = f"is not allowed: expected {DRONE_ID_RULE}"
    errors = []
    for build in (lambda: check_drone_id(did),
                  lambda: StationConfig.from_dict({"drones": {did: {}}}),
                  lambda: DroneConfig(id=did),
                  lambda: EmulatorConfig.from_dict({"drone": {"id": did}}),
                  lambda: KeySpace(did),
                  lambda: default_key_file(did, {"MAMBO_KEY_DIR": str(tmp_path)}),
                  lambda: resolve_drone_key(did, key="00" * 32, prefix="drone")):
        with pytest.raises(ConfigError) as ei:
            build()
        errors.append(ei.value.message)
    assert all(m.endswith(expected) for m in errors), errors
    assert len(set(errors)) == 1


# -------------------------------------------- limits: tilt_max, FSP model, tau tolerance


def test_tilt_max_limited_to_the_wire_limit():
    StationConfig.from_dict({"drones": {"1": {"tilt_max": ANGLE_MAX}}})
    with pytest.raises(ConfigError) as ei:
        StationConfig.from_dict({"drones": {"1": {"tilt_max": 0.55}}})
    assert ei.value.key == "drones.1.tilt_max" and "0.5" in str(ei.value)


@pytest.mark.parametrize("key,val", [("fsp_model", "smith"), ("inner_attitude_weight_scale", 0.0),
                                     ("inner_attitude_weight_scale", -1.0)])
def test_fsp_model_config_checked(key, val):
    with pytest.raises(ConfigError) as ei:
        StationConfig.from_dict({"drones": {"1": {key: val}}})
    assert ei.value.key == f"drones.1.{key}"
    ok = StationConfig.from_dict({"drones": {"1": {"fsp_model": "inner_loop", "inner_attitude_weight_scale": 100}}})
    assert ok.drones["1"].inner_attitude_weight_scale == 100.0


def test_tau_tolerance_config():
    with pytest.raises(ConfigError) as ei:
        StationConfig.from_dict({"health": {"tau_tolerance_ms": 0.0}})
    assert ei.value.key == "health.tau_tolerance_ms"
    assert math.isclose(StationConfig().health.tau_tolerance_ms, 15.0)
