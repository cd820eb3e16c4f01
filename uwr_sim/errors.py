"""Errors of the UWR plant model."""

__all__ = ['PlantError', 'StateError']


class PlantError(ValueError):
    """Base of every error the plant model raises."""


class StateError(PlantError):
    """A state or input value is not finite; the message names it."""
