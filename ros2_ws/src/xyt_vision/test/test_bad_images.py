"""Malformed images to vision_node over DDS: a corrupt or hostile publisher must not stop it.

Wrong and giant encodings, steps and sizes that do not match the data, sides
beyond any camera, truncated and oversized data: each frame must come back as a
centroid with found=false and a short reason, and the node must still find the
sphere in a good frame afterwards.
"""

from __future__ import annotations

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from test_vision_node import Exchange  # noqa: E402
from xyt_testing.bad_input import HUGE  # noqa: E402
from xyt_testing.ros import NodeProcess  # noqa: E402
from xyt_vision.image_convert import array_to_image_fields  # noqa: E402
from xyt_vision.render import MicroscopeRenderer  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

BAD_FRAMES = {
    "empty encoding": {"height": 4, "width": 4, "encoding": "", "step": 4, "data": bytes(16)},
    "upper-case": {"height": 4, "width": 4, "encoding": "MONO8", "step": 4, "data": bytes(16)},
    "100 kB encoding": {"height": 4, "width": 4, "encoding": HUGE, "step": 4, "data": bytes(16)},
    "bgra8": {"height": 4, "width": 4, "encoding": "bgra8", "step": 16, "data": bytes(64)},
    "32FC1": {"height": 4, "width": 4, "encoding": "32FC1", "step": 16, "data": bytes(64)},
    "bayer": {"height": 4, "width": 4, "encoding": "bayer_rggb8", "step": 4, "data": bytes(16)},
    "step 0": {"height": 4, "width": 4, "encoding": "mono8", "step": 0, "data": bytes(16)},
    "step short": {"height": 4, "width": 4, "encoding": "bgr8", "step": 4, "data": bytes(16)},
    "odd mono16 step": {
        "height": 4,
        "width": 4,
        "encoding": "mono16",
        "step": 9,
        "data": bytes(36),
    },
    "huge step": {
        "height": 4,
        "width": 4,
        "encoding": "mono8",
        "step": 2**32 - 1,
        "data": bytes(16),
    },
    "huge height": {
        "height": 2**32 - 1,
        "width": 4,
        "encoding": "mono8",
        "step": 4,
        "data": bytes(16),
    },
    "huge width": {
        "height": 4,
        "width": 2**31,
        "encoding": "mono8",
        "step": 2**31,
        "data": bytes(16),
    },
    "40000 px side": {
        "height": 40000,
        "width": 1,
        "encoding": "mono8",
        "step": 1,
        "data": bytes(40000),
    },
    "no data": {"height": 768, "width": 1024, "encoding": "mono8", "step": 1024, "data": b""},
    "data short": {
        "height": 768,
        "width": 1024,
        "encoding": "mono8",
        "step": 1024,
        "data": bytes(1023),
    },
    "data one byte short": {
        "height": 4,
        "width": 4,
        "encoding": "mono8",
        "step": 4,
        "data": bytes(15),
    },
    "rgb data short": {"height": 4, "width": 4, "encoding": "rgb8", "step": 12, "data": bytes(16)},
    "zero height": {"height": 0, "width": 4, "encoding": "mono8", "step": 4, "data": b""},
    "zero width": {"height": 4, "width": 0, "encoding": "mono8", "step": 0, "data": bytes(16)},
    "all black": {"height": 64, "width": 64, "encoding": "mono8", "step": 64, "data": bytes(4096)},
    "all white": {
        "height": 64,
        "width": 64,
        "encoding": "mono8",
        "step": 64,
        "data": b"\xff" * 4096,
    },
    "big-endian mono16 noise": {
        "height": 8,
        "width": 8,
        "encoding": "mono16",
        "step": 16,
        "data": bytes(range(128)),
        "is_bigendian": 1,
    },
    "1 x 1": {"height": 1, "width": 1, "encoding": "mono8", "step": 1, "data": b"\x80"},
}


@pytest.fixture(scope="module")
def vision():
    proc = NodeProcess("xyt_vision", "vision_node", params={"reliable": True})
    yield proc
    assert proc.stop() in (0, -2, 130), proc.output()


def test_malformed_images_give_a_short_reason_and_the_node_still_finds_the_sphere(ros, vision):
    exchange = Exchange(ros)
    for label, fields in BAD_FRAMES.items():
        c = exchange.ask(exchange.image(fields))
        assert not c.found, label
        assert c.reason and len(c.reason) <= 400, (label, c.reason[:100], len(c.reason))
        assert vision.returncode is None, label
    good = array_to_image_fields(MicroscopeRenderer(seed=5).render(500.0, 380.0), "mono8")
    c = exchange.ask(exchange.image(good))
    assert c.found and abs(c.u - 500.0) < 0.05 and abs(c.v - 380.0) < 0.05
