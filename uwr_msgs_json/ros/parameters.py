"""Parameters declared from settings dataclasses (description and range each), and read back."""

import dataclasses
from typing import Callable, Dict, Iterable, Sequence

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node

from uwr_msgs_json.errors import ParameterError

__all__ = ['declare_parameter', 'declare_settings', 'parameter_values', 'settings_from_node',
           'time_origin_callback']


def declare_parameter(node: Node, name: str, default, description: str,
                      low=None, high=None, read_only: bool = False) -> None:
    """Declare one parameter with its description and, for numbers, its inclusive range."""
    descriptor = ParameterDescriptor(name=name, description=description, read_only=read_only)
    if isinstance(default, bool) or isinstance(default, str):
        pass
    elif isinstance(default, int):
        descriptor.integer_range = [IntegerRange(
            from_value=int(low if low is not None else -2 ** 62),
            to_value=int(high if high is not None else 2 ** 62), step=1)]
    elif isinstance(default, float):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(low if low is not None else -1e300),
            to_value=float(high if high is not None else 1e300), step=0.0)]
    node.declare_parameter(name, default, descriptor)



def declare_settings(node: Node, settings_type: type, prefix: str = '',
                     skip: Sequence[str] = (), read_only: bool = False) -> None:
    """Declare a parameter per field of a settings dataclass, from its metadata (a field's
    own read_only, or read_only for all); a tuple default is declared as a list."""
    for spec in dataclasses.fields(settings_type):
        if spec.name in skip or 'description' not in spec.metadata:
            continue
        low, high = spec.metadata.get('range', (None, None))
        default = float(spec.default) if spec.type is float else spec.default
        if isinstance(default, tuple):
            default = list(default)
        declare_parameter(node, prefix + spec.name, default, spec.metadata['description'],
                          low, high, read_only or spec.metadata.get('read_only', False))



def parameter_values(node: Node, names: Iterable[str],
                     changes: Sequence = ()) -> Dict[str, object]:
    """Current values of names, with pending changes (rclpy Parameters) applied."""
    values = {name: node.get_parameter(name).value for name in names}
    values.update({change.name: change.value for change in changes if change.name in values})
    return values



def settings_from_node(node: Node, settings_type: type, prefix: str = '',
                       changes: Sequence = (), **overrides):
    """Build settings_type from the node's parameters (plus pending changes)."""
    names = [prefix + spec.name for spec in dataclasses.fields(settings_type)
             if node.has_parameter(prefix + spec.name)]
    values = parameter_values(node, names, changes)
    kwargs = {name[len(prefix):]: value for name, value in values.items()}
    kwargs.update(overrides)
    return settings_type(**kwargs)



def time_origin_callback(node: Node, move: Callable[[int], None]):
    """A set-parameters callback giving a new time_origin to move (in ns of ROS time).

    move raises ParameterError to refuse; its message is the service's reason. The node
    logs every accepted move.
    """
    def on_set_parameters(changes) -> SetParametersResult:
        for change in changes:
            if change.name != 'time_origin':
                continue
            origin_ns = round(change.value * 1e9)
            try:
                move(origin_ns)
            except ParameterError as error:
                return SetParametersResult(successful=False, reason=str(error))
            node.get_logger().info(f'time origin moved to {origin_ns * 1e-9:.3f} s')
        return SetParametersResult(successful=True)
    return on_set_parameters
