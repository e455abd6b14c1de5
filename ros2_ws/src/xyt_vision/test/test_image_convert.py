"""sensor_msgs/Image fields <-> arrays, and the refusals."""

import array

import cv2
import numpy as np
import pytest
from xyt_vision.image_convert import ImageFormatError, array_to_image_fields, image_to_array

RNG = np.random.default_rng(0)
GREY8 = RNG.integers(0, 256, (7, 5), dtype=np.uint8)
GREY16 = RNG.integers(0, 65536, (7, 5), dtype=np.uint16)
BGR = RNG.integers(0, 256, (7, 5, 3), dtype=np.uint8)


def _to_array(fields):
    return image_to_array(
        fields["height"],
        fields["width"],
        fields["encoding"],
        fields["step"],
        fields["data"],
        fields["is_bigendian"],
    )


def test_mono8_round_trip():
    f = array_to_image_fields(GREY8, "mono8")
    assert (f["height"], f["width"], f["step"]) == (7, 5, 5)
    out = _to_array(f)
    assert out.dtype == np.uint8 and np.array_equal(out, GREY8)


def test_mono16_round_trip_and_both_byte_orders():
    f = array_to_image_fields(GREY16, "mono16")
    assert f["step"] == 10
    assert np.array_equal(_to_array(f), GREY16)
    big = GREY16.astype(">u2").tobytes()
    out = image_to_array(7, 5, "mono16", 10, big, True)
    assert out.dtype == np.uint16 and np.array_equal(out, GREY16)
    little = GREY16.astype("<u2").tobytes()
    assert np.array_equal(image_to_array(7, 5, "mono16", 10, little, 0), GREY16)


@pytest.mark.parametrize("encoding", ["bgr8", "rgb8"])
def test_colour_becomes_grey_with_the_right_channel_order(encoding):
    pixels = BGR if encoding == "bgr8" else BGR[:, :, ::-1]
    f = array_to_image_fields(np.ascontiguousarray(pixels), encoding)
    assert f["step"] == 15
    out = _to_array(f)
    assert out.dtype == np.uint8 and out.shape == (7, 5)
    assert np.array_equal(out, cv2.cvtColor(BGR, cv2.COLOR_BGR2GRAY))
    # pure blue is dark in luma, pure red brighter, green brightest
    for bgr, grey in [((255, 0, 0), 29), ((0, 0, 255), 76), ((0, 255, 0), 150)]:
        px = np.array([[bgr]], np.uint8)
        if encoding == "rgb8":
            px = px[:, :, ::-1].copy()
        assert image_to_array(1, 1, encoding, 3, px.tobytes(), 0)[0, 0] == grey


def test_padded_rows_are_skipped():
    padded = np.zeros((7, 8), np.uint8)
    padded[:, :5] = GREY8
    padded[:, 5:] = 99
    out = image_to_array(7, 5, "mono8", 8, padded.tobytes(), 0)
    assert np.array_equal(out, GREY8)


@pytest.mark.parametrize(
    "data", [GREY8.tobytes(), bytearray(GREY8.tobytes()), array.array("B", GREY8.tobytes())]
)
def test_any_bytes_like_data(data):
    out = image_to_array(7, 5, "mono8", 5, data, 0)
    assert np.array_equal(out, GREY8)
    out[0, 0] ^= 1  # a private, writable copy
    assert np.array_equal(image_to_array(7, 5, "mono8", 5, data, 0), GREY8)


@pytest.mark.parametrize(
    "args,match",
    [
        ((7, 5, "yuv422", 10, bytes(70)), r"unsupported encoding 'yuv422'; supported: mono8"),
        ((7, 5, "bayer_rggb8", 5, bytes(35)), "unsupported encoding 'bayer_rggb8'"),
        ((7, 5, "MONO8", 5, bytes(35)), "unsupported encoding 'MONO8'"),
        ((0, 0, "mono8", 0, b""), r"empty image \(0 x 0 px\)"),
        ((7, 0, "mono8", 0, b""), "empty image"),
        ((7, 5, "mono8", 4, bytes(28)), "step 4 B is less than width 5 x 1 B/px = 5 B"),
        ((7, 5, "mono16", 5, bytes(35)), "step 5 B is less than width 5 x 2 B/px = 10 B"),
        ((7, 5, "mono16", 11, bytes(77)), "step 11 B is not a multiple of 2 B"),
        ((7, 5, "bgr8", 5, bytes(35)), "less than width 5 x 3 B/px = 15 B for bgr8"),
        ((7, 5, "mono8", 5, bytes(34)), r"data has 34 B but step 5 B x height 7 = 35 B"),
        ((7, 5, "mono8", 5, bytes(36)), "data has 36 B"),
        ((7.5, 5, "mono8", 5, bytes(35)), "height must be a non-negative integer"),
        ((-7, 5, "mono8", 5, bytes(35)), "height must be a non-negative integer"),
        ((7, 5, "mono8", 5, "not bytes"), "data is not a byte buffer"),
        ((70000, 5, "mono8", 5, bytes(35)), "exceeds"),
    ],
)
def test_bad_images_are_refused_with_the_reason(args, match):
    with pytest.raises(ImageFormatError, match=match):
        image_to_array(*args, False)


def test_image_format_error_is_a_value_error():
    assert issubclass(ImageFormatError, ValueError)


@pytest.mark.parametrize(
    "arr,encoding,match",
    [
        (GREY8, "yuv422", "unsupported encoding"),
        (GREY16, "mono8", "mono8 needs a uint8 array, got uint16"),
        (GREY8, "mono16", "mono16 needs a uint16 array, got uint8"),
        (BGR, "mono8", "mono8 needs a 2-D array"),
        (GREY8, "bgr8", r"bgr8 needs an H x W x 3 array, got shape \(7, 5\)"),
        (np.zeros((0, 5), np.uint8), "mono8", "empty image"),
        ([[1, 2]], "mono8", "expected a numpy array"),
    ],
)
def test_array_to_fields_refuses_mismatches(arr, encoding, match):
    with pytest.raises(ImageFormatError, match=match):
        array_to_image_fields(arr, encoding)


def test_non_contiguous_array_is_packed():
    view = np.zeros((8, 10), np.uint8)[::2, ::2]
    f = array_to_image_fields(view, "mono8")
    assert f["step"] == 5 and len(f["data"]) == 20
