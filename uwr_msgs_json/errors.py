"""Errors of the topic contract."""

__all__ = ['ContractError']


class ContractError(ValueError):
    """A message or JSON document breaks the contract; the message names the field."""
