"""GenICam cameras (GigE Vision, USB3 Vision, ...) through harvesters and a GenTL producer.

Every machine-vision vendor ships a GenTL producer, a ``.cti`` shared library (Allied
Vision Vimba X, Basler pylon, Teledyne FLIR Spinnaker, IDS peak, ...); harvesters opens it
with the ``genicam`` bindings and drives any of the vendor's cameras through the GenApi
feature names of the SFNC (Width, Height, OffsetX, OffsetY, PixelFormat, ExposureTime,
Gain, AcquisitionFrameRate, TriggerMode, ...). No ROS import.

Settings (`GENICAM_PARAMETERS`): the producer ``cti_file`` (default: the simulated producer
``viky.cti`` that the genicam wheel ships beside its bindings), the device by
``serial_number``, ``user_id`` or ``device_index``; ``pixel_format`` (Mono8, Mono10/12/16
as mono16 with their significant bits, colour formats as bgr8 or, with
``colour: false``, grey); ``exposure_s``, ``gain_db``, ``frame_rate``, the AOI
(``aoi_x``, ``aoi_y``, ``aoi_width``, ``aoi_height``; 0 = the sensor's full size),
``trigger`` (free_run, software, hardware line ``line0`` ..), and ``features``: any other
GenApi feature as "Name=value" strings (a parameter file's list). A feature the camera
lacks, or that is read-only, is refused with its name; a value out of the feature's range
with the range. Changing the AOI or the pixel format stops the stream, writes, restarts.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from xyt_vision.camera_backend import (
    Aoi,
    CameraError,
    CameraFrame,
    Clock,
    DeviceBusy,
    DeviceLost,
    DeviceNotFound,
    FrameTimeout,
    ParameterRefused,
    ParameterSpec,
    ProducerError,
    as_encoding,
    check_number,
    exposure_warning,
    initial_settings,
    significant_bits,
    writable_spec,
)

#: symbols every GenTL producer exports (GenTL standard 1.5, "C interface"); a shared
#: object without them is refused before harvesters loads it (it would crash the process)
GENTL_SYMBOLS = (
    "GCInitLib",
    "TLOpen",
    "TLUpdateInterfaceList",
    "IFOpenDevice",
    "DSStartAcquisition",
)


_SHARED: dict[str, list] = {}
"""One Harvester per producer file and process ([harvester, users]): a second Harvester
over the same producer sees none of its devices, the shared one says which are in use."""
_SHARED_LOCK = threading.Lock()


def _acquire_harvester(cti: str) -> Any:
    from harvesters.core import Harvester

    with _SHARED_LOCK:
        entry = _SHARED.get(cti)
        if entry is None:
            h = Harvester()
            try:
                h.add_file(cti, check_existence=True, check_validity=True)
                h.update()
            except Exception as exc:  # noqa: BLE001 - any producer failure, named
                with contextlib.suppress(Exception):
                    h.reset()
                raise ProducerError(f"GenTL producer {cti!r} failed to start: {exc}") from None
            entry = _SHARED[cti] = [h, 0]
        elif entry[1] == 0:
            entry[0].update()  # a camera plugged in since
        entry[1] += 1
        return entry[0]


def _release_harvester(cti: str) -> None:
    with _SHARED_LOCK:
        entry = _SHARED.get(cti)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] <= 0:
            del _SHARED[cti]
            with contextlib.suppress(Exception):
                entry[0].reset()


def default_cti() -> str:
    """The simulated GenTL producer the genicam wheel ships (``viky.cti``), or ''."""
    try:
        import genicam
    except ImportError:
        return ""
    path = Path(genicam.__file__).parent / "viky.cti"
    return str(path) if path.is_file() else ""


def check_producer(path: str) -> None:
    """ProducerError unless `path` is a loadable GenTL producer (.cti) exporting GenTL's C API."""
    if not path:
        raise ProducerError(
            "no GenTL producer given: set cti_file to your camera vendor's .cti (Vimba X, "
            "pylon, Spinnaker, IDS peak install one; GENICAM_GENTL64_PATH lists their folders)"
        )
    p = Path(path)
    if not p.is_file():
        raise ProducerError(f"GenTL producer {path!r} does not exist")
    try:
        lib = ctypes.CDLL(str(p))
    except OSError as exc:
        raise ProducerError(f"GenTL producer {path!r} cannot be loaded: {exc}") from None
    missing = [s for s in GENTL_SYMBOLS if not hasattr(lib, s)]
    if missing:
        raise ProducerError(
            f"{path!r} is not a GenTL producer (it does not export {', '.join(missing)})"
        )


GENICAM_PARAMETERS: dict[str, ParameterSpec] = {
    "cti_file": ParameterSpec("", "GenTL producer (.cti); '' = the genicam wheel's viky.cti", True),
    "serial_number": ParameterSpec("", "device serial number ('' = not used)", True),
    "user_id": ParameterSpec("", "device user id / user-defined name ('' = not used)", True),
    "device_index": ParameterSpec(0, "device index when neither serial nor user id is set", True),
    "pixel_format": ParameterSpec("Mono8", "GenICam PixelFormat: Mono8, Mono10, Mono12, ..."),
    "colour": ParameterSpec(False, "colour formats as bgr8 (false: converted to mono8)"),
    "exposure_s": ParameterSpec(0.0, "[s] ExposureTime (0 = leave the camera's)"),
    "gain_db": ParameterSpec(-1.0, "[dB] Gain (-1 = leave the camera's)"),
    "frame_rate": ParameterSpec(0.0, "[Hz] AcquisitionFrameRate (0 = leave the camera's)"),
    "aoi_x": ParameterSpec(0, "[px] OffsetX of the area of interest"),
    "aoi_y": ParameterSpec(0, "[px] OffsetY of the area of interest"),
    "aoi_width": ParameterSpec(0, "[px] Width of the area of interest (0 = full width)"),
    "aoi_height": ParameterSpec(0, "[px] Height of the area of interest (0 = full height)"),
    "trigger": ParameterSpec("free_run", "free_run | software | line0, line1, ... (hardware)"),
    "features": ParameterSpec([""], "other GenApi features, 'Name=value' each", True),
}
AOI_FEATURES = {
    "aoi_x": "OffsetX",
    "aoi_y": "OffsetY",
    "aoi_width": "Width",
    "aoi_height": "Height",
}
RESTART = {"pixel_format", "aoi_x", "aoi_y", "aoi_width", "aoi_height", "trigger"}


def _feature_value(text: str) -> Any:
    """A 'value' of a features entry as int, float, bool or the string itself."""
    for cast in (int, float):
        with contextlib.suppress(ValueError):
            return cast(text)
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    return text


class GenICamBackend:
    """A GenICam camera through harvesters (see the module text)."""

    name = "genicam"

    def __init__(self, settings: Mapping[str, Any] | None = None, clock: Clock = time.time_ns):
        self.settings = initial_settings(GENICAM_PARAMETERS, self.name, settings)
        self._clock = clock
        self._harvester = None
        self._cti = ""
        self._ia = None
        self._streaming = False
        self._lock = threading.RLock()
        self.device_label = ""
        self._sensor = (0, 0)
        self._last_sequence = -1
        self._offset: tuple[int, ...] = (0, 0)
        self._exposure_s = 0.0
        self.warnings: list[str] = []

    # -- connection -----------------------------------------------------------------
    def parameters(self) -> Mapping[str, ParameterSpec]:
        return GENICAM_PARAMETERS

    def open(self) -> None:
        cti = str(self.settings["cti_file"] or default_cti())
        check_producer(cti)
        with self._lock:
            self.close()
            h = _acquire_harvester(cti)
            self._cti = cti
            infos = list(h.device_info_list)
            try:
                index = self._select(infos, cti)
                ia = h.create(index)
            except CameraError:
                _release_harvester(cti)
                raise
            except Exception as exc:  # noqa: BLE001 - the producer's reason, classified
                _release_harvester(cti)
                if "in use" in str(exc).lower() or type(exc).__name__ == "ResourceInUseException":
                    raise DeviceBusy(
                        f"camera {self._describe(infos[index])} is open in another program "
                        "(close the vendor's viewer or the other xyt camera node)"
                    ) from None
                raise CameraError(
                    f"cannot open camera {self._describe(infos[index])}: {exc}"
                ) from None
            self._harvester, self._ia = h, ia
            self.device_label = self._describe(infos[index])
            nm = ia.remote_device.node_map
            self._sensor = (self._max_of(nm, "Width"), self._max_of(nm, "Height"))
            self._read_back(nm)
            try:
                self._apply_all()
            except ParameterRefused:
                self.close()
                raise

    def _select(self, infos: list, cti: str) -> int:
        if not infos:
            raise DeviceNotFound(
                f"no camera found by the GenTL producer {cti!r} (is it plugged in and powered; "
                "for GigE Vision, on the same subnet as this computer?)"
            )
        serial, user = str(self.settings["serial_number"]), str(self.settings["user_id"])
        if serial:
            hits = [i for i, d in enumerate(infos) if str(d.serial_number) == serial]
            what = f"serial number {serial!r}"
        elif user:
            hits = [i for i, d in enumerate(infos) if str(d.user_defined_name or "") == user]
            what = f"user id {user!r}"
        else:
            index = int(self.settings["device_index"])
            if not 0 <= index < len(infos):
                raise DeviceNotFound(
                    f"device_index {index}: the producer found {len(infos)} camera(s): "
                    + ", ".join(self._describe(d) for d in infos)
                )
            return index
        if not hits:
            raise DeviceNotFound(
                f"no camera with {what}; found: " + ", ".join(self._describe(d) for d in infos)
            )
        return hits[0]

    @staticmethod
    def _describe(info: Any) -> str:
        return f"{info.vendor} {info.model} serial {info.serial_number} ({info.id_})"

    @staticmethod
    def _max_of(nm: Any, feature: str) -> int:
        for name in (f"{feature}Max", f"Sensor{feature}"):
            if nm.has_node(name):
                return int(getattr(nm, name).value)
        return int(getattr(nm, feature).max)

    def close(self) -> None:
        with self._lock:
            ia, h = self._ia, self._harvester
            self._ia = self._harvester = None
            self._streaming = False
            if ia is not None:
                with contextlib.suppress(Exception):
                    ia.stop()
                with contextlib.suppress(Exception):
                    ia.destroy()
            if h is not None:
                _release_harvester(self._cti)

    def start(self) -> None:
        with self._lock:
            self._require().start()
            self._streaming = True
            self._last_sequence = -1

    def stop(self) -> None:
        with self._lock:
            if self._ia is not None and self._streaming:
                with contextlib.suppress(Exception):
                    self._ia.stop()
            self._streaming = False

    def _require(self) -> Any:
        if self._ia is None:
            raise DeviceLost("the camera is not open")
        return self._ia

    def unplug(self) -> None:
        """Destroy the device handle under the stream, as pulling the cable does (tests)."""
        with self._lock:
            if self._ia is not None:
                with contextlib.suppress(Exception):
                    self._ia.destroy()

    # -- frames ---------------------------------------------------------------------
    def grab(self, timeout_s: float) -> CameraFrame:
        """The next frame; fetches in 0.1 s slices so that stop, start and settings that
        restart the stream (from another thread) get in between."""
        deadline = time.monotonic() + max(0.0, float(timeout_s))
        while True:
            with self._lock:
                if self._streaming:
                    got = self._fetch(min(0.1, max(1e-3, deadline - time.monotonic())))
                    if got is not None:
                        return got
            if time.monotonic() >= deadline:
                raise FrameTimeout(f"no frame from {self.device_label} within {timeout_s:g} s")
            time.sleep(0.002)

    def _fetch(self, timeout_s: float) -> CameraFrame | None:
        from genicam.gentl import TimeoutException

        ia = self._require()
        try:
            valid = bool(ia.is_valid())
        except Exception:  # noqa: BLE001 - a destroyed handle
            valid = False
        if not valid:
            raise DeviceLost(f"camera {self.device_label} went away")
        try:
            with ia.fetch(timeout=timeout_s) as buf:
                arrival = self._clock()
                comp = buf.payload.components[0]
                fmt = str(comp.data_format)
                width, height = int(comp.width), int(comp.height)
                channels = max(1, int(comp.num_components_per_pixel))
                module = buf.module
                sequence = int(module.frame_id)
                incomplete = not bool(module.is_complete)
                try:
                    device_ns = int(buf.timestamp_ns) or None
                except Exception:  # noqa: BLE001 - producers without time stamps
                    device_ns = None
                image = self._to_array(comp.data, fmt, width, height, channels)
        except TimeoutException:
            return None
        except CameraError:
            raise
        except Exception as exc:  # noqa: BLE001 - a dead device raises anything
            raise DeviceLost(f"camera {self.device_label} went away: {exc}") from None
        colour = bool(self.settings["colour"])
        image, encoding, bits = as_encoding(image, significant_bits(fmt), colour)
        # offsets and exposure as last written (read back after each write, not per frame)
        aoi = Aoi(self._offset[0], self._offset[1], width, height)
        return CameraFrame(
            image=image,
            encoding=encoding,
            bit_depth=bits,
            aoi=aoi,
            arrival_ns=arrival,
            exposure_s=self._exposure_s,
            device_ns=device_ns,
            sequence=sequence,
            incomplete=incomplete,
        )

    @staticmethod
    def _to_array(data: np.ndarray, fmt: str, width: int, height: int, channels: int) -> np.ndarray:
        """The buffer as an OpenCV-order array (grey H x W, colour H x W x 3 BGR)."""
        arr = (
            np.array(data, copy=True).reshape(height, width, channels)
            if channels > 1
            else (np.array(data, copy=True).reshape(height, width))
        )
        if channels > 1:
            if fmt.startswith(("RGB", "RGBa")):
                arr = arr[:, :, [2, 1, 0]]
            elif fmt.startswith(("BGR", "BGRa")):
                arr = arr[:, :, :3]
            arr = np.ascontiguousarray(arr)
        return arr

    @staticmethod
    def _exposure_now(nm: Any) -> float:
        if nm.has_node("ExposureTime"):
            with contextlib.suppress(Exception):
                return float(nm.ExposureTime.value) * 1e-6  # SFNC: microseconds
        return 0.0

    # -- settings -------------------------------------------------------------------
    @property
    def sensor_size(self) -> tuple[int, int]:
        return self._sensor

    @property
    def frame_period_s(self) -> float:
        if self._ia is None:
            return 0.0
        nm = self._ia.remote_device.node_map
        if nm.has_node("AcquisitionFrameRate"):
            with contextlib.suppress(Exception):
                return 1.0 / float(nm.AcquisitionFrameRate.value)
        return 0.0

    def _apply_all(self) -> None:
        for entry in self.settings["features"] or []:
            if not str(entry).strip():
                continue
            name, sep, value = str(entry).partition("=")
            if not sep:
                raise ParameterRefused("features", entry, "not of the form Name=value")
            self._write(name.strip(), _feature_value(value.strip()), "features")
        for key in ("pixel_format", "aoi_width", "aoi_height", "aoi_x", "aoi_y", "trigger"):
            self._apply(key, self.settings[key])
        for key in ("exposure_s", "gain_db", "frame_rate"):
            self._apply(key, self.settings[key])

    def _node(self, feature: str, setting: str) -> Any:
        nm = self._require().remote_device.node_map
        if not nm.has_node(feature):
            raise ParameterRefused(setting, feature, f"this camera has no GenApi feature {feature}")
        node = getattr(nm, feature)
        # GenApi EAccessMode: 0 NI, 1 NA, 2 WO, 3 RO, 4 RW
        if int(node.get_access_mode()) not in (2, 4):
            raise ParameterRefused(setting, feature, f"GenApi feature {feature} is not writable")
        return node

    def _write(self, feature: str, value: Any, setting: str) -> None:
        node = self._node(feature, setting)
        if hasattr(node, "symbolics") and isinstance(value, str):
            options = tuple(node.symbolics)
            if value not in options:
                raise ParameterRefused(
                    setting, value, f"{feature} takes one of {', '.join(options)}"
                )
        elif (
            hasattr(node, "min") and isinstance(value, (int, float)) and not isinstance(value, bool)
        ):
            lo, hi = node.min, node.max
            if not lo <= value <= hi:
                raise ParameterRefused(setting, value, f"{feature} outside [{lo}, {hi}]")
        try:
            node.value = value
        except Exception as exc:  # noqa: BLE001 - GenApi's own reason
            raise ParameterRefused(setting, value, f"{feature}: {exc}") from None

    def _apply(self, key: str, value: Any) -> None:
        nm = self._require().remote_device.node_map
        if key == "pixel_format":
            self._write("PixelFormat", str(value), key)
        elif key in AOI_FEATURES:
            feature = AOI_FEATURES[key]
            full = self._sensor[0] if key in ("aoi_width", "aoi_x") else self._sensor[1]
            v = check_number(key, value, 0, full, integer=True)
            if key in ("aoi_width", "aoi_height") and v == 0:
                v = int(getattr(nm, feature).max) if nm.has_node(feature) else full
            if key in ("aoi_x", "aoi_y") and v == 0 and not nm.has_node(feature):
                return
            self._write(feature, int(v), key)
        elif key == "exposure_s":
            if float(check_number(key, value, 0.0, 3600.0)) > 0:
                self._write("ExposureTime", float(value) * 1e6, key)
        elif key == "gain_db":
            if float(check_number(key, value, -1.0, 1000.0)) >= 0:
                self._write("Gain", float(value), key)
        elif key == "frame_rate":
            if float(check_number(key, value, 0.0, 1e6)) > 0:
                if nm.has_node("AcquisitionFrameRateEnable"):
                    self._write("AcquisitionFrameRateEnable", True, key)
                self._write("AcquisitionFrameRate", float(value), key)
        elif key == "trigger":
            mode = str(value)
            if mode == "free_run":
                if nm.has_node("TriggerMode"):
                    self._write("TriggerMode", "Off", key)
                return
            source = "Software" if mode == "software" else mode.capitalize()
            if mode != "software" and not mode.startswith("line"):
                raise ParameterRefused(key, value, "not free_run, software or lineN")
            self._write("TriggerSelector", "FrameStart", key)
            self._write("TriggerSource", source, key)
            self._write("TriggerMode", "On", key)
        elif key == "colour":
            if not isinstance(value, bool):
                raise ParameterRefused(key, value, "not a bool")
        self._read_back(nm)
        warning = exposure_warning(self._exposure_s, self.frame_period_s)
        self.warnings = [warning] if warning else []

    def _read_back(self, nm: Any) -> None:
        """Cache what each frame reports: the AOI's offsets and the exposure time."""
        self._offset = tuple(
            int(getattr(nm, f).value) if nm.has_node(f) else 0 for f in ("OffsetX", "OffsetY")
        )
        self._exposure_s = self._exposure_now(nm)

    def set_parameter(self, name: str, value: Any) -> Any:
        writable_spec(GENICAM_PARAMETERS, self.name, name, value)
        with self._lock:
            old = self.settings[name]
            restart = self._streaming and name in RESTART
            if restart:
                self.stop()
            try:
                self._apply(name, value)
                self.settings[name] = value
            except ParameterRefused:
                with contextlib.suppress(ParameterRefused):
                    self._apply(name, old)
                raise
            finally:
                if restart:
                    self.start()
        return value

    def set_aoi(self, aoi: Aoi) -> None:
        """Set the AOI's four features at once: offsets to 0 first, then the size, then the
        offsets (single writes in some order can be refused on the way); refused whole
        (the old AOI written back); the stream restarts."""
        with self._lock:
            old = {k: self.settings[k] for k in AOI_FEATURES}
            new = {"aoi_x": aoi.x, "aoi_y": aoi.y, "aoi_width": aoi.width, "aoi_height": aoi.height}
            restart = self._streaming
            if restart:
                self.stop()
            try:
                self._write_aoi(new)
                self.settings.update(new)
            except ParameterRefused:
                with contextlib.suppress(ParameterRefused):
                    self._write_aoi(old)
                raise
            finally:
                if restart:
                    self.start()

    def _write_aoi(self, values: Mapping[str, Any]) -> None:
        for key in ("aoi_x", "aoi_y"):
            self._apply(key, 0)
        for key in ("aoi_width", "aoi_height", "aoi_x", "aoi_y"):
            self._apply(key, values[key])

    def trigger_software(self) -> None:
        """Fire one software trigger (trigger: software)."""
        self._node("TriggerSoftware", "trigger").execute()

    def get_parameter(self, name: str) -> Any:
        if name in AOI_FEATURES and self._ia is not None:
            nm = self._ia.remote_device.node_map
            if nm.has_node(AOI_FEATURES[name]):
                return int(getattr(nm, AOI_FEATURES[name]).value)
        if name == "pixel_format" and self._ia is not None:
            return str(self._ia.remote_device.node_map.PixelFormat.value)
        if name == "frame_rate" and self.frame_period_s > 0:
            return 1.0 / self.frame_period_s
        return self.settings[name]

    def feature(self, name: str) -> Any:
        """A GenApi feature's value read from the device (ParameterRefused if it has none)."""
        nm = self._require().remote_device.node_map
        if not nm.has_node(name):
            raise ParameterRefused("feature", name, f"this camera has no GenApi feature {name}")
        return getattr(nm, name).value

    def status(self) -> dict[str, str]:
        return {
            "device": self.device_label,
            "producer": os.path.basename(str(self.settings["cti_file"] or default_cti())),
            "pixel_format": str(self.settings["pixel_format"]),
        }
