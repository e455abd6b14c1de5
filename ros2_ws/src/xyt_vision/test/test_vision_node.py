"""vision_node as its own process over DDS: centroids of rendered frames, reasons, drops.

Best-effort images of 786 kB to 2.4 MB are often lost between processes with Fast DDS's
default transports (see config/fastdds_large_images.xml); on a loaded machine a 2.4 MB
bgr8 frame was lost 200 times in a row. So the module's vision_node runs with
``reliable:=true`` and the tests publish reliably (these tests are about what the node
answers, not about the transport). The default best-effort subscription has a test of
its own, with frames small enough for any transport. Every exchange still re-publishes
until the answer for that frame's stamp arrives.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from xyt_testing.image_exchange import Exchange  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402
from xyt_vision.image_convert import array_to_image_fields  # noqa: E402
from xyt_vision.render import MicroscopeRenderer  # noqa: E402

pytestmark = pytest.mark.ros

TOL_PX = 0.03


@pytest.fixture(scope="module")
def vision():
    proc = NodeProcess("xyt_vision", "vision_node", params={"reliable": True})
    yield proc
    assert proc.stop() in (0, -2, 130), proc.output()


@pytest.fixture
def exchange(ros, vision):
    return Exchange(ros)


def test_centroids_of_rendered_frames_in_every_encoding(exchange):
    rng = np.random.default_rng(4)
    r8 = MicroscopeRenderer(seed=1)
    r16 = MicroscopeRenderer(seed=2, bit_depth=16)
    cases = []
    for encoding in ("mono8", "mono8", "mono8", "bgr8", "rgb8", "mono16"):
        u, v = rng.uniform(150, 870), rng.uniform(150, 610)
        if encoding == "mono16":
            fields = array_to_image_fields(r16.render(u, v), "mono16")
        else:
            grey = r8.render(u, v)
            pixels = grey if encoding == "mono8" else np.repeat(grey[:, :, None], 3, axis=2)
            fields = array_to_image_fields(pixels, encoding)
        cases.append((encoding, u, v, exchange.image(fields, frame_id=f"cam_{encoding}")))
    for encoding, u, v, msg in cases:
        c = exchange.ask(msg)
        assert c.found, (encoding, c.reason)
        assert c.reason == ""
        assert abs(c.u - u) < TOL_PX and abs(c.v - v) < TOL_PX, (encoding, c.u - u, c.v - v)
        assert abs(c.u_binary - u) < 0.3 and abs(c.v_binary - v) < 0.3
        assert c.radius == pytest.approx(107.1, abs=1.0)
        assert 0.85 < c.circularity <= 1.0 and 0.5 < c.contrast < 0.8
        assert c.header.stamp == msg.header.stamp and c.header.frame_id == f"cam_{encoding}"


@pytest.mark.parametrize(
    "fields,reason",
    [
        (
            {"height": 4, "width": 4, "encoding": "yuv422", "step": 8, "data": bytes(32)},
            "bad image: unsupported encoding 'yuv422'",
        ),
        (
            {"height": 768, "width": 1024, "encoding": "mono8", "step": 1024, "data": bytes(99)},
            "bad image: data has 99 B but step 1024 B x height 768",
        ),
        ({"height": 0, "width": 0, "encoding": "mono8", "step": 0, "data": b""}, "bad image: empt"),
        (
            {"height": 4, "width": 4, "encoding": "mono16", "step": 7, "data": bytes(28)},
            "bad image: step 7 B is less than",
        ),
        (array_to_image_fields(np.full((768, 1024), 128, np.uint8), "mono8"), "blank image"),
        (
            array_to_image_fields(MicroscopeRenderer(seed=3).render(-900.0, 0.0), "mono8"),
            "no sphere",
        ),
        (
            array_to_image_fields(MicroscopeRenderer(seed=3).render(20.0, 300.0), "mono8"),
            "touches border",
        ),
    ],
    ids=["encoding", "size", "empty", "step", "blank", "no-sphere", "border"],
)
def test_bad_frames_give_found_false_with_the_reason(exchange, vision, fields, reason):
    c = exchange.ask(exchange.image(fields))
    assert not c.found
    assert c.reason.startswith(reason), c.reason
    assert math.isnan(c.u) and math.isnan(c.v)
    assert vision.returncode is None  # still running


def test_invalid_parameters_are_refused_by_name():
    proc = NodeProcess(
        "xyt_vision", "vision_node", params={"min_radius_px": 150.0, "max_radius_px": 100.0}
    )
    assert proc.wait(60) == 2
    assert "max_radius_px (100.0) must be >= min_radius_px (150.0)" in proc.output()
    proc.stop()
    proc = NodeProcess("xyt_vision", "vision_node", params={"threshold_method": "mean"})
    assert proc.wait(60) == 2
    assert "threshold_method must be 'otsu' or 'fixed'" in proc.output()
    proc.stop()


def test_overload_drops_the_oldest_and_reports_it(ros):
    # its own name and topics: the module's vision_node may be running beside it
    remap = ["-r", "__node:=vision_overload", "-r", "/camera/image_raw:=/overload/image"]
    remap += ["-r", "/xyt/centroid:=/overload/centroid"]
    proc = NodeProcess(
        "xyt_vision",
        "vision_node",
        ["--ros-args", *remap],
        params={"queue_size": 1, "fault_processing_delay": 0.3, "reliable": True},
    )
    try:
        ex = Exchange(ros, "/overload/image", "/overload/centroid")
        diags = ros.collect(DiagnosticArray, "/diagnostics")
        frame = array_to_image_fields(MicroscopeRenderer(seed=5).render(500.0, 400.0), "mono8")
        first = ex.ask(ex.image(frame))  # the node is up and matched
        assert first.found
        burst = [ex.image(frame) for _ in range(30)]
        done = threading.Event()

        def send():  # 30 frames in ~0.6 s while each takes > 0.3 s to process
            for msg in burst:
                ex.pub.publish(msg)
                done.wait(0.02)

        sender = threading.Thread(target=send)
        sender.start()
        sender.join(timeout=30)

        def status():
            for arr in reversed(diags):
                for s in arr.status:
                    if s.name == "vision_overload: centroid":
                        return {kv.key: kv.value for kv in s.values}, s
            return None

        def settled():
            st = status()
            if st is None:
                return None
            values, s = st
            keys = ("frames_received", "frames_processed", "frames_dropped", "frames_queued")
            n = {k: int(values[k]) for k in keys}
            if n["frames_dropped"] and n["frames_queued"] == 0:
                with ex.lock:
                    published = len(ex.centroids)
                quiet = n["frames_received"] == n["frames_processed"] + n["frames_dropped"]
                if quiet and n["frames_processed"] == published:
                    return n, s
            return None

        counts, _ = wait_for(settled, 90, "diagnostics reporting the drops")
        assert counts["frames_dropped"] >= 1
        assert counts["frames_processed"] >= 2  # the first frame and the burst's last
        # a WARN status named the drops in the period they happened
        warned = [
            s
            for arr in diags
            for s in arr.status
            if s.name == "vision_overload: centroid" and s.level == DiagnosticStatus.WARN
        ]
        assert any("dropped" in s.message for s in warned)
        # frames are processed in order (the queue drops its oldest, see test_frame_queue)
        with ex.lock:
            stamps = [c.header.stamp.nanosec for c in ex.centroids]
        assert stamps == sorted(stamps)
        assert stamps[-1] > first.header.stamp.nanosec
        assert ex.ask(ex.image(frame)).found  # and the node carries on
    finally:
        assert proc.stop() in (0, -2, 130), proc.output()


def test_the_default_best_effort_subscription_answers(ros):
    """Without `reliable`, vision_node takes sensor-data (best-effort) images."""
    remap = ["-r", "__node:=vision_best_effort", "-r", "/camera/image_raw:=/best_effort/image"]
    remap += ["-r", "/xyt/centroid:=/best_effort/centroid"]
    proc = NodeProcess("xyt_vision", "vision_node", ["--ros-args", *remap])
    try:
        ex = Exchange(ros, "/best_effort/image", "/best_effort/centroid", reliable=False)
        blank = array_to_image_fields(np.full((96, 128), 128, np.uint8), "mono8")  # 12 kB
        c = ex.ask(ex.image(blank, frame_id="small"))
        assert not c.found and c.reason.startswith("blank image"), c.reason
        assert c.header.frame_id == "small"
    finally:
        assert proc.stop() in (0, -2, 130), proc.output()


def test_diagnostics_come_without_frames(ros, vision):
    """Diagnostics come once per second even without frames (and say so)."""
    msg = ros.wait_for_message(
        DiagnosticArray,
        "/diagnostics",
        lambda a: any(s.name == "vision_node: centroid" for s in a.status),
        timeout=60,
    )
    s = next(s for s in msg.status if s.name == "vision_node: centroid")
    values = {kv.key: kv.value for kv in s.values}
    assert values["frames_dropped"] == "0" and values["queue_size"] == "2"
    assert s.level == DiagnosticStatus.OK
