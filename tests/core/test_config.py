"""The run configuration schema: defaults, unknown keys, type/range errors naming the key."""
import pytest

from sandswim_core.config import (DEFAULT_CONFIG_YAML, available_presets, default_config, from_mapping,
                                  load_config, load_preset, parse_yaml)
from sandswim_core.errors import ConfigError


def test_default_is_the_contract_robot():
    cfg = default_config()
    assert cfg.robot.segments == 7 and cfg.wave.motors == 6
    assert cfg.robot.segment_length == pytest.approx(0.48 / 7)
    assert cfg.servo.calibration[0].us_per_rad == pytest.approx(572.96)
    assert len(cfg.servo.calibration) == 6
    assert cfg.medium.preset == "plastic-6mm-reference"
    assert "plastic-6mm-reference" in available_presets()
    assert load_preset("plastic-6mm-reference")["C_S"] == 34.4


def test_partial_file_overrides_defaults_and_keeps_annotations(tmp_path):
    p = tmp_path / "run.yaml"
    p.write_text("wave: {frequency: 0.5, x-note: hello}\nextra: {operator: ada}\n")
    cfg = load_config(p)
    assert cfg.wave.frequency == 0.5 and cfg.wave.amplitude == 1.15
    assert cfg.wave.extra == {"x-note": "hello"}
    assert cfg.extra == {"extra": {"operator": "ada"}}
    again = parse_yaml(cfg.to_yaml())
    assert again.wave == cfg.wave and again.extra == cfg.extra


@pytest.mark.parametrize("override,fragment", [
    ({"wave": {"frequency": -1.0}}, "wave.frequency = -1.0: must be in (0, 20] Hz"),
    ({"wave": {"frequency": "fast"}}, "wave.frequency = 'fast': must be a number"),
    ({"wave": {"frequency": float("nan")}}, "wave.frequency = nan: must be a finite number"),
    ({"wave": {"motors": 2.5}}, "wave.motors = 2.5: must be an integer"),
    ({"robot": {"segments": 1}}, "robot.segments = 1: must be in [2, 200]"),
    ({"robot": {"length": -0.48}}, "robot.length = -0.48: must be in (0, 10] m"),
    ({"robot": {"depth": -0.01}}, "robot.depth = -0.01: must be in [0, 1]"),
    ({"robot": {"start": {"x": "a"}}}, "robot.start.x = 'a'"),
    ({"servo": {"model": "SG90"}}, "servo.model = 'SG90': must be one of HSR-5980SG"),
    ({"medium": {"preset": "nope"}}, "medium.preset = 'nope': unknown preset"),
    ({"medium": {"model": "fem"}}, "medium.model = 'fem': must be one of rft, dem"),
    ({"wave": {"motors": 5}}, "wave.motors = 5: must be robot.segments - 1 = 6"),
    ({"servo": {"calibration": {"center_us": 1500, "us_per_rad": 500, "min_us": 2000, "max_us": 1000}}},
     "servo.calibration.min_us = 2000: must be below max_us"),
    ({"servo": {"calibration": [{"center_us": 1500, "us_per_rad": 500, "min_us": 600, "max_us": 2400}]}},
     "servo.calibration has 1 entries"),
    ({"robot": "big"}, "robot = 'big': must be a mapping"),
])
def test_bad_values_name_key_value_and_range(override, fragment):
    with pytest.raises(ConfigError) as e:
        from_mapping(override)
    assert fragment in str(e.value)
    assert "\n" not in str(e.value)


def test_per_joint_calibration_with_direction_and_offset():
    cals = [{"center_us": 1500, "us_per_rad": 572.96, "min_us": 600, "max_us": 2400,
             "direction": -1 if i == 2 else 1, "offset_us": 10.0 * i} for i in range(6)]
    cfg = from_mapping({"servo": {"calibration": cals}})
    assert cfg.servo.calibration[2].direction == -1
    assert cfg.servo.calibration[5].offset_us == 50.0
    lo, hi = cfg.servo.calibration[5].angle_range()
    assert hi == pytest.approx((2400 - 1550) / 572.96)


def test_malformed_yaml_is_one_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("wave: {frequency: 1.0\nrobot: [")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "malformed YAML at line" in str(e.value) and "\n" not in str(e.value)


def test_missing_file_and_non_mapping():
    with pytest.raises(ConfigError, match="cannot read"):
        load_config("/nonexistent/run.yaml")
    with pytest.raises(ConfigError, match="must be a YAML mapping"):
        parse_yaml("- 1\n- 2\n")


def test_embedded_default_yaml_is_valid():
    assert parse_yaml(DEFAULT_CONFIG_YAML).wave.amplitude == 1.15


def test_misspelt_key_is_refused_naming_the_closest_valid_key(tmp_path):
    p = tmp_path / "run.yaml"
    p.write_text("wave: {frequncy: 3}\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert "wave.frequncy: unknown key; did you mean wave.frequency?" in msg and "\n" not in msg
    with pytest.raises(ConfigError, match=r"camera\.hieght: unknown key; did you mean camera\.height"):
        from_mapping({"camera": {"hieght": 1.2}})
    with pytest.raises(ConfigError, match=r"sim\.fine_segmnts: .*did you mean sim\.fine_segments"):
        from_mapping({"sim": {"fine_segmnts": 49}})
    with pytest.raises(ConfigError, match=r"^wav: unknown key; did you mean wave\?"):
        from_mapping({"wav": {"frequency": 2}})


def test_an_extra_key_unlike_any_valid_one_is_kept_with_a_warning(caplog):
    """CONTRACT §5 allows extra keys: one that is no misspelling is kept (and said so)."""
    import logging

    with caplog.at_level(logging.WARNING, logger="sandswim.config"):
        cfg = from_mapping({"robot": {"material": "PLA"}, "operator": "ada"})
    assert cfg.robot.extra == {"material": "PLA"} and cfg.extra["operator"] == "ada"
    text = caplog.text
    assert "robot.material: not a key sandswim reads" in text and "operator: not a key" in text


def test_every_key_the_code_reads_is_known_and_annotations_are_kept():
    cfg = from_mapping({"camera": {"height": 1.5}, "sim": {"fine_segments": 49},
                        "servo": {"counters": 2, "gap_us": 50},
                        "robot": {"marker_diameter": 0.02, "mast_diameter": 0.004},
                        "medium": {"bed": "bed.npz"}, "dem": {"params": {"mu_pb": 0.4}},
                        "wave": {"x-note": "tried on Tuesday"},
                        "extra": {"operator": "ada"}, "x-lab": "B12"})
    assert cfg.camera.extra == {"height": 1.5} and cfg.servo.extra["counters"] == 2
    assert cfg.wave.extra == {"x-note": "tried on Tuesday"}
    assert cfg.extra["extra"] == {"operator": "ada"} and cfg.extra["x-lab"] == "B12"
    with pytest.raises(ConfigError, match=r"camera\.height = -1.0: must be in \(0, 20\]"):
        from_mapping({"camera": {"height": -1.0}})


@pytest.mark.parametrize("data", [b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe", b"\xff" * 64,
                                  b"wave: {frequency: 1}\x00\x01", b"\x00"])
def test_binary_config_file_gives_one_line_error(tmp_path, data):
    p = tmp_path / "run.yaml"
    p.write_bytes(data)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value)


def test_config_command_on_a_binary_file_says_so_in_one_line(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    p = tmp_path / "photo.yaml"
    p.write_bytes(bytes(range(256)) * 4)
    res = subprocess.run([str(Path(sys.executable).with_name("sandswim")), "config", str(p)],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().count("\n") == 0 and "not a YAML text file" in res.stderr
