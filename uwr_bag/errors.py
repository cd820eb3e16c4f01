"""Errors of uwr_bag."""

__all__ = ['BagError']


class BagError(ValueError):
    """A bag that is missing, not a rosbag2 MCAP bag, damaged, or asked for the impossible."""
