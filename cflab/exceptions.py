"""Every error cflab raises, in one place, under one base class :class:`CflabError`.

Catch :class:`CflabError` to handle anything cflab refuses; the second bases (``ValueError``,
``RuntimeError``) are kept where callers rely on them (a bad configuration value is still a
``ValueError``, a device failure still a ``RuntimeError``).

Hierarchy::

    CflabError
    ├── ConfigError (ValueError)              bad configuration field or file
    ├── DatasetError (ValueError)             malformed data-set folder
    ├── CalibrationError (ValueError)         unusable calibration inputs
    ├── ATICalibrationError (ValueError)      unreadable F/T calibration file
    ├── CatheterNotFoundError (ValueError)    no catheter in a frame
    ├── MarkerNotFoundError (ValueError)      no ArUco marker in a frame
    ├── OutOfDistributionError (RuntimeError) a frame unlike the estimator's training data
    ├── ModelFolderError (ValueError)         a saved estimator folder is incomplete or corrupt
    ├── RequestError (ValueError)             a request line the firmware rejects (emulators)
    ├── ReplyParseError (ValueError)          a corrupted or malformed firmware reply
    └── DeviceError (RuntimeError)            a device refused or failed an operation
        ├── TravelLimitError (ValueError)     a stage move would leave the travel limits
        ├── LinkLostError                     serial/DAQ/camera link lost or timed out
        │   └── DaqTimeoutError
        ├── DeviceErrorCode                   the firmware answered with a coded error
        │   └── DeviceTravelLimitError (TravelLimitError)
        ├── ProtocolVersionError              the board speaks another protocol
        ├── CameraError                       camera cannot be opened / gives no frames
        ├── ServoError                        a Dynamixel servo failed
        │   └── ServoLimitError (ValueError)
        └── DaqDriverError                    the DAQ refused an operation
            ├── DaqNotInstalledError
            └── DaqTimeoutError (LinkLostError)
"""

from __future__ import annotations

__all__ = [
    "CflabError", "ConfigError", "DatasetError", "CalibrationError", "ATICalibrationError",
    "CatheterNotFoundError", "MarkerNotFoundError", "OutOfDistributionError", "ModelFolderError",
    "RequestError", "ReplyParseError",
    "DeviceError", "TravelLimitError", "LinkLostError", "DeviceErrorCode",
    "DeviceTravelLimitError", "ProtocolVersionError", "CameraError", "ServoError",
    "ServoLimitError", "DaqDriverError", "DaqNotInstalledError", "DaqTimeoutError",
]


class CflabError(Exception):
    """Base class of every error cflab raises on purpose."""


# ------------------------------------------------------------------------------ inputs and files
class ConfigError(CflabError, ValueError):
    """A configuration field or file is invalid; the message names the file and the field."""


class DatasetError(CflabError, ValueError):
    """A data-set folder is malformed; the message names the file, rows or field."""


class CalibrationError(CflabError, ValueError):
    """Calibration inputs are unusable (too few views, mixed sizes, unreadable files)."""


class ATICalibrationError(CflabError, ValueError):
    """A calibration file is unreadable, malformed or unsuitable; the message names file and
    element."""


class CatheterNotFoundError(CflabError, ValueError):
    """No catheter found in a frame (e.g. Algorithm 1's first search column has no catheter
    pixel)."""


class MarkerNotFoundError(CflabError, ValueError):
    """No marker of the requested dictionary (and ids) was found in the image."""


class OutOfDistributionError(CflabError, RuntimeError):
    """A frame is unlike the estimator's training data (its estimate must not be used)."""


class ModelFolderError(CflabError, ValueError):
    """A saved estimator folder is missing a file or holds a corrupt one (the message names it)."""


class RequestError(CflabError, ValueError):
    """A request line the firmware rejects before decoding it; ``seq`` is the guess it echoes."""

    def __init__(self, code, seq: int, msg: str) -> None:
        super().__init__(f"{getattr(code, 'name', code)}: {msg}")
        self.code = code
        self.seq = seq


class ReplyParseError(CflabError, ValueError):
    """A reply line that is corrupted or malformed."""


# ------------------------------------------------------------------------------ devices
class DeviceError(CflabError, RuntimeError):
    """A device refused or failed an operation."""


class TravelLimitError(DeviceError, ValueError):
    """A stage move would leave the configured travel limits; nothing was moved."""


class LinkLostError(DeviceError):
    """The link to a device (serial, DAQ, camera) was lost or timed out."""


class DeviceErrorCode(DeviceError):
    """The firmware answered a request with a coded error.

    Attributes
    ----------
    code : ErrorCode or int
        The firmware's error code (:class:`cflab.hardware.uno_protocol.ErrorCode`).
    seq : int
        Sequence number of the request.
    command : str
        The request line's command and arguments.
    """

    def __init__(self, code: int, seq: int, command: str) -> None:
        super().__init__(f"firmware refused {command!r} (seq {seq}): error {int(code)} "
                         f"{getattr(code, 'name', '?')}")
        self.code = code
        self.seq = seq
        self.command = command


class DeviceTravelLimitError(DeviceErrorCode, TravelLimitError):
    """The firmware refused a move that would leave its travel limits (``LIMIT``); nothing
    moved."""


class ProtocolVersionError(DeviceError):
    """The board does not speak this driver's protocol version (or is not a cflab board)."""


class CameraError(DeviceError):
    """The camera (device, file or folder, named in the message) cannot be opened or gives no
    frames."""


class ServoError(DeviceError):
    """A servo did not answer, answered corrupted, or answered with an error (alert bit or
    result error).

    Attributes
    ----------
    servo : str
        Servo name (``"roll"``, ``"knob"``) or ``"id N"``.
    dxl_id : int
    error : int
        The status packet's error byte (0 for communication failures).
    hardware_error : int
        Hardware Error Status bits when the alert bit was set (else 0).
    """

    def __init__(self, msg: str, servo: str = "", dxl_id: int = -1, error: int = 0,
                 hardware_error: int = 0) -> None:
        super().__init__(msg)
        self.servo, self.dxl_id = servo, dxl_id
        self.error, self.hardware_error = error, hardware_error


class ServoLimitError(ServoError, ValueError):
    """A goal outside the servo's configured limits; nothing was sent."""


class DaqDriverError(DeviceError):
    """The DAQ refused an operation (bad device or channel, read failure); names device and NI
    code."""


class DaqNotInstalledError(DaqDriverError):
    """The ``nidaqmx`` package or NI's NI-DAQmx runtime is not installed."""


class DaqTimeoutError(DaqDriverError, LinkLostError):
    """The DAQ delivered no samples within the timeout."""
