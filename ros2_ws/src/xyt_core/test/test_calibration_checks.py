"""Only physical calibrations: every value checked, files read safely."""

import math
import os

import numpy as np
import pytest
import yaml
from xyt_core.records.calibration import (
    MAX_FILE_BYTES,
    Calibration,
    CalibrationFileError,
    read_calibration,
    write_calibration,
)
from xyt_core.records.calibration_checks import CalibrationError
from xyt_core.records.text import MESSAGE_LIMIT, PATH_LIMIT, bounded, bounded_path


def self_cal(**changes) -> Calibration:
    fields = dict(
        method="self",
        gamma=-0.0096,
        length=86.9e-6,
        tau=4.31,
        scale=0.9379e-6,
        parameter_names=("gamma", "length", "tau"),
        std_dev=(1e-4, 2e-7, 3e-3),
        covariance=((1e-8, 0.0, 0.0), (0.0, 4e-14, 0.0), (0.0, 0.0, 9e-6)),
        measurement_count=72,
    )
    fields.update(changes)
    return Calibration(**fields)


def yaml_doc(**parameters) -> dict:
    doc = self_cal().to_dict()
    doc["parameters"].update(parameters)
    return doc


def write_doc(tmp_path, doc, name="c.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("length", -0.001),
        ("length", 0.0),
        ("length", math.nan),
        ("length", math.inf),
        ("scale", -1.0),
        ("scale", 0.0),
        ("gamma", 2.0),
        ("tau", math.nan),
        ("zeta", -math.inf),
        ("u0", math.inf),
    ],
)
def test_unphysical_values_are_refused_naming_the_field(tmp_path, field, value):
    with pytest.raises(CalibrationError, match=field):
        self_cal(**{field: value})
    with pytest.raises(CalibrationFileError, match=field) as info:
        read_calibration(write_doc(tmp_path, yaml_doc(**{field: value})))
    assert len(str(info.value)) <= MESSAGE_LIMIT


def test_classical_needs_every_parameter():
    with pytest.raises(CalibrationError, match="zeta is NaN"):
        self_cal(method="classical")


def test_negative_scale_from_an_identification_is_refused():
    from xyt_core.identification.solver import identify_self_calibration
    from xyt_core.protocol.synthetic import self_calibration_dataset

    d = self_calibration_dataset(seed=2)
    result = identify_self_calibration(d.x, d.y, d.theta)
    with pytest.raises(CalibrationError, match="scale must be > 0"):
        Calibration.from_identification(result, scale=-1.0)
    assert math.isnan(Calibration.from_identification(result).scale)  # unknown is fine
    cal = Calibration.from_identification(result, scale=1e-6)
    with pytest.raises(CalibrationError, match="length"):
        cal.with_updates(length=-cal.length)


def test_angles_are_wrapped_into_documented_intervals(tmp_path):
    cal = self_cal(tau=4.31 + 4 * math.pi, zeta=math.pi + 0.5, u0=1.0, v0=2.0)
    assert cal.tau == pytest.approx(4.31, abs=1e-12)
    assert cal.zeta == pytest.approx(0.5 - math.pi, abs=1e-12)
    assert self_cal(tau=-1e-18).tau == 0.0  # never the excluded upper end 2 pi
    back = read_calibration(write_doc(tmp_path, yaml_doc(tau=-math.pi / 2)))
    assert back.tau == pytest.approx(1.5 * math.pi)


@pytest.mark.parametrize(
    ("covariance", "match"),
    [
        (((1e-8, 0.0), (0.0, 4e-14)), "3 x 3"),
        (((1e-8, 1e-11, 0.0), (0.0, 4e-14, 0.0), (0.0, 0.0, 9e-6)), "symmetric"),
        (((1e-8, 2e-8, 0.0), (2e-8, 1e-8, 0.0), (0.0, 0.0, 9e-6)), "positive semi-definite"),
        (((-1e-8, 0.0, 0.0), (0.0, 4e-14, 0.0), (0.0, 0.0, 9e-6)), "negative"),
        (((1e-8, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, 9e-6)), "inf"),
        (((1e-8, 0.0, 0.0), (0.0, math.nan, 0.0), (0.0, 0.0, 9e-6)), "NaN for length"),
    ],
)
def test_covariance_must_be_symmetric_psd_of_the_right_size(covariance, match):
    with pytest.raises(CalibrationError, match=match):
        self_cal(covariance=covariance)


def test_undetermined_parameters_keep_inf_std_and_nan_covariance(tmp_path):
    nan = math.nan
    cal = self_cal(
        std_dev=(1e-4, math.inf, math.inf),
        covariance=((1e-8, nan, nan), (nan, nan, nan), (nan, nan, nan)),
    )
    back = read_calibration(write_calibration(tmp_path / "u.yaml", cal))
    assert back.std_dev[1] == math.inf and math.isnan(back.covariance[1][1])
    with pytest.raises(CalibrationError, match=r"std_dev\[0\]"):
        self_cal(std_dev=(-1.0, 1.0, 1.0))
    with pytest.raises(CalibrationError, match=r"std_dev\[2\]"):
        self_cal(std_dev=(1.0, 1.0, nan))


def test_huge_integer_in_yaml_is_a_clear_error(tmp_path):
    path = tmp_path / "big.yaml"
    text = write_calibration(tmp_path / "ok.yaml", self_cal()).read_text()
    path.write_text(text.replace("length: 8.69e-05", "length: " + "9" * 400))
    assert path.read_text() != text
    with pytest.raises(CalibrationFileError, match="parameters.length is an integer too large"):
        read_calibration(path)
    doc = yaml_doc()
    doc["measurement_count"] = 10**400
    with pytest.raises(CalibrationFileError, match="measurement_count"):
        read_calibration(write_doc(tmp_path, doc))


def test_non_utf8_and_non_mapping_files_are_clear_errors(tmp_path):
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"format: xyt\xff\xfe\n")
    with pytest.raises(CalibrationFileError, match="not UTF-8"):
        read_calibration(binary)
    for text, what in (("- 1\n- 2\n", "a list"), ("42\n", "an integer"), ("", "nothing")):
        p = tmp_path / "x.yaml"
        p.write_text(text)
        with pytest.raises(CalibrationFileError, match=f"expected a mapping.*{what}"):
            read_calibration(p)
    p.write_text("a: [1, 2\n")
    with pytest.raises(CalibrationFileError, match="not valid YAML at line 2"):
        read_calibration(p)


def test_errors_never_quote_the_file_and_are_bounded(tmp_path):
    secret = "root:x:0:0:SECRET-LINE:~root:/bin/sh"
    p = tmp_path / "passwd"
    p.write_text(secret + "\n" + secret + "\n")
    with pytest.raises(CalibrationFileError) as info:
        read_calibration(p)
    assert "SECRET" not in str(info.value)
    gamma = yaml_doc()["parameters"] | {"gamma": "SECRET-GAMMA" * 300}
    for change in ({"method": "SECRET-METHOD"}, {"format": "SECRET" * 500}, {"parameters": gamma}):
        bad = {**yaml_doc(), **change}
        with pytest.raises(CalibrationFileError) as info:
            read_calibration(write_doc(tmp_path, bad))
        assert "SECRET" not in str(info.value)
    long = tmp_path / ("d" * 250)
    long.mkdir()
    with pytest.raises(CalibrationFileError) as info:
        read_calibration(long / "missing.yaml")
    assert len(str(info.value)) <= MESSAGE_LIMIT and "no such" in str(info.value)


def test_only_bounded_regular_files_are_read(tmp_path):
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    with pytest.raises(CalibrationFileError, match="not a regular file"):
        read_calibration(fifo)  # refused, not blocked on
    with pytest.raises(CalibrationFileError, match="not a regular file"):
        read_calibration(tmp_path)
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * (MAX_FILE_BYTES + 1))
    with pytest.raises(CalibrationFileError, match=f"limit of {MAX_FILE_BYTES} bytes"):
        read_calibration(big)


def test_alias_bomb_in_extra_is_refused(tmp_path):
    ok = write_calibration(tmp_path / "ok.yaml", self_cal()).read_text()
    levels = ['a0: &a0 ["x", "x", "x", "x", "x", "x", "x", "x", "x"]']
    for k in range(1, 9):
        refs = ", ".join([f"*a{k - 1}"] * 9)
        levels.append(f"  a{k}: &a{k} [{refs}]")
    levels[0] = "  " + levels[0]
    bomb = ok.replace("extra: {}", "extra:\n" + "\n".join(levels))
    assert bomb != ok
    p = tmp_path / "bomb.yaml"
    p.write_text(bomb)
    with pytest.raises(CalibrationFileError, match="aliases expanded"):  # the YAML loader's bound
        read_calibration(p)


def test_bounded_cuts_and_flattens():
    assert bounded("a\nb\x00c") == "a b c"
    text = bounded("x" * 5000)
    assert len(text) == MESSAGE_LIMIT and text.endswith("...")
    assert bounded(12345, limit=4) == "1..."
    with pytest.raises(ValueError):
        bounded("abc", limit=2)


def test_bounded_path_keeps_a_real_path_whole_and_a_long_ones_end():
    # a session file under a home folder; pytest-xdist's worker temporary folder (80 cut it)
    real = "/srv/operator/xyt_data/sessions/2026-12-25T13-00-00_commission/calibration.yaml"
    worker = "/var/pytest-of-root/pytest-1/popen-gw0/test_export_urdf_cli_help_and_0/missing.yaml"
    assert bounded_path(real) == real and bounded_path(worker) == worker
    deep = "/d" * 200 + "/calibration.yaml"
    shown = bounded_path(deep)
    assert len(shown) == PATH_LIMIT and shown.startswith("...")
    assert shown.endswith("/d/calibration.yaml")


def test_valid_round_trip_is_unchanged(tmp_path):
    cal = self_cal(zeta=-0.025, u0=841.0, v0=157.5)
    first = write_calibration(tmp_path / "r.yaml", cal)
    back = read_calibration(first)
    assert write_calibration(tmp_path / "again.yaml", back).read_text() == first.read_text()
    assert back.parameters == pytest.approx(cal.parameters, nan_ok=True)
    np.testing.assert_array_equal(back.covariance_matrix(), cal.covariance_matrix())
