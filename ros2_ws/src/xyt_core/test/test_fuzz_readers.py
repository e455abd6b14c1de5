"""Property-based fuzzing of the dataset CSV and calibration YAML readers: bad input gets a
clear error, never a crash.

Any byte string either loads into a valid object or raises the reader's documented
error type (DatasetFormatError, CalibrationFileError) with a bounded message; never
another exception. Each test is bounded (max_examples) so the suite stays fast.
"""

import math

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from xyt_core.records.calibration import (
    Calibration,
    CalibrationFileError,
    read_calibration,
    write_calibration,
)
from xyt_core.records.dataset import (
    COLUMNS,
    Dataset,
    DatasetError,
    DatasetFormatError,
    read_dataset,
    rows_for_method,
)
from xyt_core.records.text import MESSAGE_LIMIT

FUZZ = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def check_dataset_bytes(path, data: bytes) -> None:
    path.write_bytes(data)
    try:
        d = read_dataset(path)
    except DatasetFormatError as exc:
        assert len(str(exc)) <= MESSAGE_LIMIT
        return
    assert isinstance(d, Dataset)
    n = len(d)
    for name in ("x", "y", "theta", "u", "v", "pose", "cycle", "sequence", "lines"):
        assert getattr(d, name).shape == (n,)
    for name in ("x", "y", "theta"):
        assert all(math.isfinite(v) for v in getattr(d, name))
    for method in ("self", "classical"):
        try:
            rows, _ = rows_for_method(d, method)
        except DatasetError as exc:
            assert len(str(exc)) <= MESSAGE_LIMIT
        else:
            assert len(rows) > 0
    try:
        d.scale_m_per_px  # noqa: B018
    except DatasetFormatError:
        pass


@FUZZ
@given(data=st.binary(max_size=2000))
def test_dataset_reader_on_any_bytes(work, data):
    check_dataset_bytes(work / "any.csv", data)


_FINITE = st.floats(min_value=-1e3, max_value=1e3).map(repr)
_CELLS = st.one_of(
    _FINITE,
    _FINITE,
    st.integers(0, 100).map(str),
    st.sampled_from(["", "0", "-1", "1e-4", "nan", "inf", "1e400", "9" * 400, "self", '"1"', " "]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.text(max_size=8),
)
_NAMES = st.sampled_from(COLUMNS + ("x", "", "u_px ", '"y_m"'))


def _valid_cell(name: str) -> st.SearchStrategy[str]:
    if name in ("index", "pose", "cycle"):
        return st.integers(0, 100).map(str)
    if name == "sequence":
        return st.sampled_from(["self", "classical", "validate", ""])
    if name in ("u_px", "v_px", "servo_error_px", "stamp_s"):
        return st.one_of(_FINITE, st.just(""))
    return _FINITE


@st.composite
def csv_like(draw) -> bytes:
    """Text shaped like a dataset: metadata, a header of known names, rows of cells."""
    meta = draw(st.lists(st.sampled_from([
        "# format_version: 1", "# format_version: 2", "# scale_m_per_px: -1",
        "# scale_m_per_px: 9.4e-07", "# scale_m_per_px: x", "# note", "",
    ]), max_size=3))  # fmt: skip
    shape = draw(st.integers(0, 3))
    if shape == 0:
        header = list(COLUMNS)
    elif shape == 1:
        header = draw(st.permutations(["x_m", "y_m", "theta_rad", "u_px", "v_px"]))
    elif shape == 2:
        header = draw(st.permutations(["x_m", "y_m", "theta_rad"]))
    else:
        header = draw(st.lists(_NAMES, min_size=1, max_size=7))
    width = len(header) + draw(st.sampled_from([0, 0, 0, 0, -1, 1]))
    names = [str(h).strip().strip('"') for h in header] + ["x_m"] * 2
    rows = [
        [
            draw(st.one_of(_valid_cell(names[k]), _valid_cell(names[k]), _CELLS))
            for k in range(width)
        ]
        for _ in range(draw(st.integers(0, 6)))
    ]
    lines = meta + [",".join(header)] + [",".join(r) for r in rows]
    sep = draw(st.sampled_from(["\n", "\r\n"]))
    text = sep.join(lines) + (sep if draw(st.booleans()) else "")
    return text.encode("utf-8", "surrogatepass")


@FUZZ
@given(data=csv_like())
def test_dataset_reader_on_dataset_like_text(work, data):
    check_dataset_bytes(work / "like.csv", data)


def check_calibration_bytes(path, data: bytes) -> None:
    path.write_bytes(data)
    try:
        cal = read_calibration(path)
    except CalibrationFileError as exc:
        assert len(str(exc)) <= MESSAGE_LIMIT
        return
    assert isinstance(cal, Calibration)
    for name, value in cal.parameters.items():
        assert not math.isinf(value), name
    if math.isfinite(cal.length):
        assert cal.length > 0
    if math.isfinite(cal.scale):
        assert cal.scale > 0
    if math.isfinite(cal.tau):
        assert 0.0 <= cal.tau < 2 * math.pi
    if math.isfinite(cal.zeta):
        assert -math.pi <= cal.zeta < math.pi
    # what was read can be written and read back
    again = read_calibration(write_calibration(path.with_suffix(".out.yaml"), cal))
    assert again.parameter_names == cal.parameter_names


@FUZZ
@given(data=st.binary(max_size=2000))
def test_calibration_reader_on_any_bytes(work, data):
    check_calibration_bytes(work / "any.yaml", data)


_VALID = Calibration(
    method="classical",
    gamma=-0.006,
    length=17.0e-6,
    tau=2.53,
    scale=0.94e-6,
    zeta=-0.025,
    u0=841.0,
    v0=157.5,
    parameter_names=("gamma", "length", "tau"),
    std_dev=(1e-4, 2e-7, 3e-3),
    covariance=((1e-8, 0.0, 0.0), (0.0, 4e-14, 0.0), (0.0, 0.0, 9e-6)),
    measurement_count=1081,
).to_dict()

_SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=10),
    st.sampled_from([".nan", "nan", "xyt_calibration/1", "self", "none", "gamma"]),
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)
_PATHS = st.sampled_from([
    ("format",), ("method",), ("parameters",), ("parameters", "length"),
    ("parameters", "scale"), ("parameters", "tau"), ("identified",),
    ("identified", "names"), ("identified", "std_dev"), ("identified", "covariance"),
    ("residuals",), ("residuals", "rms_m"), ("measurement_count",), ("extra",),
    ("identified_at",), ("dataset_path",),
])  # fmt: skip


@st.composite
def calibration_like(draw) -> bytes:
    """A valid calibration document with a few values replaced by arbitrary YAML."""
    doc = yaml.safe_load(yaml.safe_dump(_VALID))
    for _ in range(draw(st.integers(0, 2))):
        path = draw(_PATHS)
        target = doc
        for key in path[:-1]:
            target = target.get(key) if isinstance(target, dict) else None
        if isinstance(target, dict):
            if draw(st.integers(0, 3)):
                number = st.floats(allow_nan=True, allow_infinity=True)
                target[path[-1]] = draw(st.one_of(number, number, _VALUES))
            else:
                target.pop(path[-1], None)
    return yaml.safe_dump(doc, allow_unicode=True).encode("utf-8", "surrogatepass")


@FUZZ
@given(data=calibration_like())
def test_calibration_reader_on_calibration_like_yaml(work, data):
    check_calibration_bytes(work / "like.yaml", data)
