"""The errors of the rig driver: every fault it detects is a ``RigError``, with a message naming the cause."""

from __future__ import annotations


class RigError(Exception):
    """Base of every fault the driver raises.

    ``estop_outcome`` is set when the driver tried an emergency stop on the way out (it says whether the
    ESTOP frame went out), and is appended to the message.
    """

    estop_outcome: str | None = None

    def __str__(self) -> str:
        message = super().__str__()
        return f"{message} ({self.estop_outcome})" if self.estop_outcome else message


class RigConnectionError(RigError):
    """The port cannot be opened, or the connection was lost (unplugged, closed by the other side)."""


class RigTimeout(RigError):
    """A write did not complete, or no reply came, within its timeout."""


class HandshakeError(RigError):
    """The device did not answer HELLO in time, or speaks another protocol version."""


class RigProtocolError(RigError):
    """A frame with a valid CRC but a malformed payload, or a NACK from the device."""


class RigSafetyError(RigError):
    """An episode was aborted for safety: a limit, a device flag (fault, e-stop, watchdog), a stuck sensor."""
