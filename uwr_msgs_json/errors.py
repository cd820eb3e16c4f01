"""Errors of the topic contract and of the parameters every package shares."""

__all__ = ['ContractError', 'ParameterError']


class ContractError(ValueError):
    """A message or JSON document breaks the contract; the message names the field."""


class ParameterError(ValueError):
    """A model, controller or simulation parameter is out of its range; the message names it."""
