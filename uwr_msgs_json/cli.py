"""Command-line plumbing shared by the uwr console scripts: options from settings dataclasses."""

import argparse
import dataclasses
import os
import sys
from typing import Callable, Optional, Sequence

from uwr_msgs_json.dependencies import missing_module_message

__all__ = ['add_settings_options', 'settings_from_args', 'HelpFormatter', 'run_cli']


def _option(name: str, prefix: str) -> str:
    return '--' + (prefix + name).replace('_', '-')


def add_settings_options(parser: argparse.ArgumentParser, settings_type: type,
                         prefix: str = '', skip: Sequence[str] = (),
                         choices: Optional[dict] = None) -> None:
    """Add one option per field of settings_type, with its description, default and type."""
    choices = choices or {}
    group = parser.add_argument_group(settings_type.__name__)
    for spec in dataclasses.fields(settings_type):
        if spec.name in skip:
            continue
        low, high = spec.metadata.get('range', (None, None))
        help_text = spec.metadata.get('description', '')
        if low is not None:
            help_text += f'; range [{low}, {high}]'
        group.add_argument(_option(spec.name, prefix), dest=prefix + spec.name,
                           type=spec.type if spec.type in (int, float) else str,
                           default=spec.default, choices=choices.get(spec.name),
                           metavar=None if spec.name in choices else spec.name.upper(),
                           help=help_text)


def settings_from_args(args: argparse.Namespace, settings_type: type, prefix: str = '',
                       **overrides):
    """Build settings_type from the options add_settings_options added."""
    values = {spec.name: getattr(args, prefix + spec.name)
              for spec in dataclasses.fields(settings_type)
              if hasattr(args, prefix + spec.name)}
    values.update(overrides)
    return settings_type(**values)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """--help with each option's default, where it has one (not `(default: None)`, `''`,
    or a flag's False)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        default = action.default
        if default is None or default is False or default == '' or \
                default is argparse.SUPPRESS or not action.help:
            return action.help or ''
        return super()._get_help_string(action)


def run_cli(program: str, body: Callable[[], int]) -> int:
    """Run body; turn a ValueError or OSError into one line on stderr and exit code 2 (a
    closed pipe, `| head`, ends it quietly with 0)."""
    try:
        return body()
    except BrokenPipeError:  # `| head` took what it wanted: not an error of this program
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # the interpreter's last flush goes nowhere
        return 0
    except (ValueError, OSError) as error:
        print(f'{program}: error: {error}', file=sys.stderr)
        return 2
    except ModuleNotFoundError as error:  # a lazily imported one: casadi, matplotlib
        print(f'{program}: error: {missing_module_message(error.name)}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
