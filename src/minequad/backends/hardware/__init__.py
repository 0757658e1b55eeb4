"""The real robot behind the Backend interface: one module per device, a thin thread per driver.

``HardwareBackend`` (:mod:`.backend`) runs the device drivers on a wall clock: Ouster OS-1 lidar and
IMU over UDP (:mod:`.ouster`), the HC-05 Bluetooth inquiry over a serial port (:mod:`.hc05`) and the
ZED Mini as a UVC camera with its factory calibration (:mod:`.zed`), the FLIR Boson's Y16 video and
serial control (:mod:`.boson`), the RealSense T265's odometry through pyrealsense2 (:mod:`.t265`) and
the Rajant radios' link quality from their tool's output (:mod:`.rajant`). :mod:`.replay` is the
sensor side of the Ouster protocol, for replaying recordings to the backend. Streams without a driver
(pico flexx, mainboard actuation) are refused by name.
"""

from minequad.backends.hardware.backend import (  # noqa: E402
    NO_DRIVER,
    DriverMissing,
    HardwareBackend,
    HardwareConfig,
    load_hardware_config,
)

__all__ = ["NO_DRIVER", "DriverMissing", "HardwareBackend", "HardwareConfig", "load_hardware_config"]
