"""A corpus of malformed images to vision_node over DDS: each refused with a reason, the node alive.

Wrong and giant encodings, steps and sizes that do not match the data, sides
beyond any camera, truncated and oversized data: each frame must come back as a
centroid with found=false and a short reason, and the node must still find the
sphere in a good frame afterwards.
"""

from __future__ import annotations

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from xyt_testing.bad_input import BAD_FRAMES  # noqa: E402
from xyt_testing.image_exchange import Exchange  # noqa: E402
from xyt_testing.ros import NodeProcess  # noqa: E402
from xyt_vision.image_convert import array_to_image_fields  # noqa: E402
from xyt_vision.render import MicroscopeRenderer  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]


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
