"""Errors of the UWR plant model."""

__all__ = ['PlantError', 'ParameterError', 'StateError']


class PlantError(ValueError):
    """Base of every error the plant model raises."""


class ParameterError(PlantError):
    """A model or simulation parameter is out of its range; the message names it."""


class StateError(PlantError):
    """A state or input value is not finite; the message names it."""
