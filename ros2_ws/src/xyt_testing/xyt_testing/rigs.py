"""Fake rigs for the protocol's ROS-free tests: stages and a camera on the kinematic model.

- `FakeRig`: stages that reach their target within `position_sigma` (with optional
  backlash), a camera whose centroid is the true tool tip's image plus noise (truth:
  `TRUE`, `CAMERA`, the paper's figures), and the faults a sequence must survive
  (`abort_move`, `cancel_after`, `vision_dead`).
- `BenchClockedRig`: `FakeRig` on a bench clock (BenchTiming's seconds per move and frame),
  with `bench_span_s()` as RosRig keeps it.
- `ClockedRig`: stages, camera and vision node on one simulated clock, for pipelined
  collection: a move takes its travel, settling and the driver's round trip; the camera
  takes a frame every `FRAME` s, showing where the stage is at that instant (moving or
  not), and its centroid arrives `VISION` s later. Its `capture` returns once a frame
  stamped after the settle is taken, `resolve` waits for that frame's centroid. Noise is
  keyed by the move's target and how often it was visited, so the sequential and the
  pipelined path see the same data whatever the timing.

ROS-free (numpy and xyt_core only), so the science's tests import it without ROS.
"""

from __future__ import annotations

import math
import zlib

import numpy as np
from xyt_core.design.bench_time import BenchTiming
from xyt_core.model.kinematics import robot_to_image, tool_tip_position
from xyt_core.model.paper import PAPER_CAMERA, PAPER_SELF_CALIBRATION
from xyt_core.protocol.rig import CentroidSample, Joints, MoveFailed, PendingSample

TRUE = PAPER_SELF_CALIBRATION  # the simulated truth of the fakes: the paper's figures
CAMERA = PAPER_CAMERA
CENTRE = (511.5, 383.5)  # [px] the image centre
RADIUS_PX = 107.0  # the sphere's radius in the image: a centroid closer to a border fails

# ClockedRig's timing
FRAME = 1 / 7.5  # [s] camera period
VISION = 0.06  # [s] frame stamp -> centroid arrival
INFO = 0.002  # [s] frame stamp -> "frame taken" (CameraInfo) arrival
ROUND_TRIP = 0.02  # [s] goal -> motion start, settle -> result
SETTLE = 0.05  # [s]
SPEED = 1e-3  # [m/s]
NS = 1_000_000_000


class FakeRig:
    """Stages that reach their target within `position_sigma`, a camera with centroid noise."""

    def __init__(
        self, seed=0, position_sigma=0.05e-6, centroid_sigma=0.05, start=(0, 0, 0), backlash=0.0
    ):
        self.rng = np.random.default_rng(seed)
        self.q = np.array(start, dtype=float)  # true platform
        self.backlash = backlash
        self.direction = np.ones(2)
        self.position_sigma = position_sigma
        self.centroid_sigma = centroid_sigma
        self.moves = 0
        self.frames = 0
        self.cancel_after = None
        self.abort_move = None
        self.vision_dead = False

    def move(self, x, y, theta):
        if self.abort_move is not None and self.moves == self.abort_move:
            raise MoveFailed("driver aborted the move: axis x stuck")
        self.moves += 1
        noise = self.rng.normal(0, self.position_sigma, 2)
        target = np.array([x, y])
        reading = self.reading()[:2]
        moved = target != reading
        self.direction[moved] = np.sign(target - reading)[moved]
        # The loop drives the encoder to the target; the platform lags by half the backlash.
        platform = target - 0.5 * self.backlash * self.direction + noise
        self.q = np.array([platform[0], platform[1], theta])
        return Joints(*self.reading())

    def reading(self):
        r = self.q.copy()
        r[:2] += 0.5 * self.backlash * self.direction
        return r

    def measure(self):
        if self.vision_dead:
            from xyt_core.protocol.rig import VisionTimeout

            raise VisionTimeout("no centroid within 2.0 s after the move")
        self.frames += 1
        w = robot_to_image(tool_tip_position(*self.q, TRUE), CAMERA)
        w = w + self.rng.normal(0, self.centroid_sigma, 2)
        inside = RADIUS_PX < w[0] < 1023 - RADIUS_PX and RADIUS_PX < w[1] < 767 - RADIUS_PX
        sample = CentroidSample(inside, float(w[0]), float(w[1]), float(self.frames),
                                "" if inside else "touches border")  # fmt: skip
        return sample, Joints(*self.reading())

    def cancelled(self):
        return self.cancel_after is not None and self.moves >= self.cancel_after


class BenchClockedRig(FakeRig):
    """FakeRig on a bench clock (BenchTiming's seconds per move and frame), with
    `bench_span_s()` from the first move to the last frame, as RosRig keeps it."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.timing = BenchTiming()
        self.t = 0.0
        self.first_move = self.last_frame = None
        self.frames_used = 0  # a BenchClock: frames not counted here (the run's own count)
        self.start_joints = None

    def move(self, x, y, theta):
        before = self.reading()
        joints = super().move(x, y, theta)
        self.first_move = self.t if self.first_move is None else self.first_move
        self.t += self.timing.move_s(before, (x, y, theta))
        return joints

    def measure(self):
        self.t += self.timing.frame_period_s
        self.last_frame = self.t
        return super().measure()

    def bench_span_s(self):
        return self.last_frame - self.first_move


class ClockedRig:
    """Stages, camera and vision node on one simulated clock (`t`, s); see the module."""

    def __init__(self, capture=True, position_sigma=0.05e-6, centroid_sigma=0.05):
        self.t = 0.0
        self.q = np.zeros(3)  # true platform where the last move ended
        self.path = [(-math.inf, 0.0, self.q.copy(), self.q.copy())]  # t0, t1, from, to
        self.settled = 0.0
        self.position_sigma = position_sigma
        self.centroid_sigma = centroid_sigma
        self.visits: dict[tuple, int] = {}
        self.noise_key: tuple = ()
        self.events: list[tuple[str, float, object]] = []  # (what, time, detail)
        self.bad_frames: set[int] = set()  # frame numbers whose centroid is not found
        self.frame_keys: dict[int, tuple] = {}  # frame -> noise key of the pose it shows
        self.last_frame = -1
        self.pipeline = capture  # False: a rig without pipelining, today's path

    def cancelled(self):
        return False

    def _rng(self, *extra):
        return np.random.default_rng(zlib.crc32(repr((self.noise_key, extra)).encode()))

    def move(self, x, y, theta):
        key = (round(x * 1e12), round(y * 1e12), round(theta * 1e9))
        visit = self.visits.get(key, 0)
        self.visits[key] = visit + 1
        self.noise_key = (key, visit)
        error = self._rng("q").normal(0, self.position_sigma, 2)
        target = np.array([x, y, theta]) + np.r_[error, 0.0]
        start = self.t + ROUND_TRIP
        travel = max(np.max(np.abs(target[:2] - self.q[:2])) / SPEED, abs(target[2] - self.q[2]))
        self.path.append((start, start + travel, self.q.copy(), target.copy()))
        self.events.append(("move", self.t, (x, y, theta)))
        self.q = target
        self.settled = start + travel + SETTLE
        self.t = self.settled + ROUND_TRIP
        return Joints(x, y, theta)

    def platform_at(self, t):
        """True platform (x, y, theta) at time t and whether it is moving then."""
        for t0, t1, a, b in reversed(self.path):
            if t >= t0:
                if t >= t1:
                    return b, t < t1 + SETTLE
                return a + (b - a) * (t - t0) / (t1 - t0), True
        raise AssertionError(t)

    def _next_frame(self, after):
        """The first frame stamped after `after` and after the last one used."""
        frame = max(math.floor(after / FRAME) + 1, self.last_frame + 1)
        self.last_frame = frame
        self.frame_keys[frame] = self.noise_key
        return frame

    def _centroid(self, frame):
        stamp = frame * FRAME
        q, _moving = self.platform_at(stamp)
        w = robot_to_image(tool_tip_position(*q, TRUE), CAMERA)
        rng = np.random.default_rng(zlib.crc32(repr((self.frame_keys[frame], "w")).encode()))
        w = w + rng.normal(0, self.centroid_sigma, 2)
        found = frame not in self.bad_frames and 0 < w[0] < 1023 and 0 < w[1] < 767
        return CentroidSample(found, float(w[0]), float(w[1]), stamp, "" if found else "dropped")

    def measure(self):
        frame = self._next_frame(self.settled)
        self.t = max(self.t, frame * FRAME + VISION)
        self.events.append(("centroid", self.t, frame))
        return self._centroid(frame), Joints(*self.commanded())

    def commanded(self):
        (_, _, (x, y, theta)) = next(e for e in reversed(self.events) if e[0] == "move")
        return x, y, theta

    def capture(self):
        frame = self._next_frame(self.settled)
        self.t = max(self.t, frame * FRAME + INFO)
        self.events.append(("frame", self.t, frame))
        return PendingSample((round(frame * FRAME * NS),), Joints(*self.commanded()))

    def resolve(self, pending):
        (stamp_ns,) = pending.stamps_ns
        frame = round(stamp_ns / NS / FRAME)
        self.t = max(self.t, frame * FRAME + VISION)
        self.events.append(("centroid", self.t, frame))
        return self._centroid(frame), pending.joints
