"""Exceptions of the ``calibration`` package.

Every error says what was wrong and what to do about it, and is raised before anything is
written. They derive from :class:`sim.errors.ConfigError`, which the command lines turn
into a one-line message and exit code 2.
"""

from __future__ import annotations

from sim.errors import ConfigError


class CalibrationFailure(ConfigError):
    """Base of the calibration errors."""


class BoardError(CalibrationFailure):
    """A board description that is malformed, or a board spec string that cannot be read."""


class DetectionError(CalibrationFailure):
    """No usable detection: no tags, tags of another family, tags not on the board, too
    few corners."""


class CalibrationInputError(CalibrationFailure):
    """Inputs the solver cannot use: images of different sizes, too few views or poses."""


class CalibrationFileError(CalibrationFailure):
    """A calibration file that is missing, malformed, of another version or another robot."""
