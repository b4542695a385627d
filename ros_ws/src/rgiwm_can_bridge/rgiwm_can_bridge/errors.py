"""Errors of the CAN bridge: one hierarchy, so that a caller can count each kind separately.

``CodecError`` is the root of everything the codec raises for a frame that must not be used;
the receive path catches it, counts it by class (``type(err).__name__``) and drops the frame.
Foreign errors (cantools, python-can) are wrapped with ``raise ... from err``.
"""

from __future__ import annotations

__all__ = [
    'CodecError', 'UnknownFrameError', 'FrameFormatError', 'DlcError', 'ChecksumError',
    'SignalValueError', 'SequenceError', 'RepeatedCounterError', 'CounterJumpError',
    'EncodeError',
]


class CodecError(Exception):
    """A CAN frame could not be encoded or must not be used (base class)."""

    def __init__(self, message: str, arbitration_id: int | None = None) -> None:
        super().__init__(message if arbitration_id is None
                         else f'0x{arbitration_id:03X}: {message}')
        self.arbitration_id = arbitration_id


class UnknownFrameError(CodecError):
    """The identifier is not one of the DBC's frames (or not one this receiver listens to)."""


class FrameFormatError(CodecError):
    """Remote, error, extended-ID or CAN FD frame where a classic data frame was expected."""


class DlcError(CodecError):
    """The data length code differs from the DBC's length for this identifier."""


class ChecksumError(CodecError):
    """The CRC byte does not match the CRC computed over the data ID and the payload."""


class SignalValueError(CodecError):
    """A decoded signal holds a value the DBC does not define (for example an unknown state)."""


class SequenceError(CodecError):
    """The alive counter breaks the expected sequence (base class)."""


class RepeatedCounterError(SequenceError):
    """The alive counter did not advance: a repeated (or frozen-sender) frame."""


class CounterJumpError(SequenceError):
    """The alive counter advanced by more than the allowed delta: frames were lost."""


class EncodeError(CodecError):
    """A value cannot be put into a frame (non-finite, out of the signal's range, bad field)."""
