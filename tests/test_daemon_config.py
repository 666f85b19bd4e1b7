"""Daemon configuration: defaults fly the demo, every bad key is one error naming it."""

import tomllib

import pytest

from companiond.config import ConfigError, DaemonConfig, config_to_toml, load_config, parse_config


def test_generated_example_round_trips_to_the_defaults():
    text = config_to_toml()
    config = parse_config(tomllib.loads(text), source="example.toml")
    assert config == DaemonConfig(source="example.toml")


def test_example_config_in_repository_is_current(tmp_path):
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "systemd" / "companiond.toml"
    assert example.read_text() == config_to_toml(), "regenerate systemd/companiond.toml"


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[control]\nratehz = 5", "control.ratehz"),
        ("[control]\nrate_hz = 500", "control.rate_hz"),
        ("[control]\nrate_hz = 'fast'", "control.rate_hz"),
        ("[control]\nsafe_mode = 'MANUAL'", "control.safe_mode"),
        ("[control]\nautostart = 1", "control.autostart"),
        ("[limits]\nmax_bank_deg = nan", "limits.max_bank_deg"),
        ("[bus]\nlisten = 'tcp/127.0.0.1:7447'", "bus.listen"),
        ("[logging]\nkeep_tlogs = 2.5", "logging.keep_tlogs"),
        ("[vehicle]\nheartbeat_timeout_s = 0", "vehicle.heartbeat_timeout_s"),
        ("mystery = 1", "mystery"),
        ("[limits]\nmin_throttle = 0.9\nmax_throttle = 0.1", "limits.min_throttle"),
        ("[estimator]\nmag_declination_deg = 190", "estimator.mag_declination_deg"),
        ("[estimator]\nmag_declination_deg = '12E'", "estimator.mag_declination_deg"),
        ("[estimator]\nuse_compass = 'yes'", "estimator.use_compass"),
        ("[estimator]\ndeclination = 12", "estimator.declination"),
    ],
)
def test_bad_values_name_the_key(text, key):
    with pytest.raises(ConfigError) as err:
        parse_config(tomllib.loads(text), source="bad.toml")
    message = str(err.value)
    assert message.startswith("bad.toml: ")
    assert key in message
    assert "\n" not in message


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[control\nrate_hz = 5")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(broken)


def test_a_valid_override_is_taken(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[control]\nrate_hz = 50\nautostart = true\n[bus]\nenabled = false\n")
    config = load_config(path)
    assert config.control.rate_hz == 50.0 and isinstance(config.control.rate_hz, float)
    assert config.control.autostart is True
    assert config.bus.enabled is False
    assert config.limits == DaemonConfig().limits


def test_the_magnetic_declination_reaches_the_ekf_in_radians(tmp_path):
    from companiond.daemon import Daemon

    class NoLink:
        pass

    # default: the compass is not fused (no declination known), as EkfParams' default
    assert Daemon(DaemonConfig(), NoLink()).ekf_params.mag_declination_rad is None
    path = tmp_path / "c.toml"
    path.write_text("[estimator]\nuse_compass = true\nmag_declination_deg = -12.25\n")
    config = load_config(path)
    assert config.estimator.mag_declination_deg == -12.25
    ekf = Daemon(config, NoLink()).ekf_params
    assert ekf.mag_declination_rad == pytest.approx(-0.21380283336930536, abs=1e-15)
    assert ekf.use_magnetometer
    # on the edge of the range, and off again: the value alone does not switch the compass on
    assert parse_config({"estimator": {"use_compass": True, "mag_declination_deg": 180}}) \
        .estimator.mag_declination_rad == pytest.approx(3.141592653589793)
    assert parse_config({"estimator": {"mag_declination_deg": 5}}) \
        .estimator.mag_declination_rad is None
