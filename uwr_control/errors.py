"""Errors of the controllers and reference paths."""

__all__ = ['ControlError', 'ConfigError', 'InputError']


class ControlError(ValueError):
    """Base of every error the control code raises."""


class ConfigError(ControlError):
    """A controller or path parameter is out of its range; the message names it."""


class InputError(ControlError):
    """A state or reference given to a controller is not usable; the message names it."""
