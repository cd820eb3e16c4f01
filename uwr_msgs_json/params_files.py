"""ROS 2 parameters files and `-p` overrides read as rcl and rclpy (Jazzy) read them.

rcl parses every `--params-file` and `-p [node:]name:=value` of a command line, in order, into
one table of node keys (`/**`, `/**/node`, `node`, `/ns/node`, nested namespace keys joined
with `/`), each key where it first appeared, a later value of the same key and name replacing
the earlier. rclpy then applies to a node every key whose pattern matches its fully qualified
name (`/*` one namespace token, `/**` any number), in the table's order: so a key that first
appeared later wins, whichever file it is in. Nothing here imports rclpy; the tests hold it
against rclpy's own parameters for the same files.
"""

import difflib
import re
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import yaml

__all__ = ['PARAMS_KEY', 'ROS_OWN_PARAMETERS', 'ParamsError', 'ParameterTable', 'load_file',
           'parse_override', 'node_matches', 'node_schema']

PARAMS_KEY = 'ros__parameters'
#: Parameters rclpy declares on every node.
ROS_OWN_PARAMETERS = ('use_sim_time', 'start_type_description_service')
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')


class ParamsError(ValueError):
    """A parameters file or override that is not valid, or names what no node has."""


def node_matches(key: str, node_fqn: str) -> bool:
    """Whether a parameters-file node key applies to the node of that fully qualified name
    (rclpy: `/` prepended, `/*` turned into one namespace token, matched whole)."""
    pattern = key if key.startswith('/') else '/' + key
    try:  # as rclpy does: the text replaced, the rest read as a regular expression
        return re.fullmatch(pattern.replace('/*', r'(/\w+)'), node_fqn, re.ASCII) is not None
    except re.error:
        return False


def _flatten(prefix: str, values: Mapping, out: Dict[str, object], where: str) -> None:
    for name, value in values.items():
        if not isinstance(name, str) or not name:
            raise ParamsError(f'{where}: parameter name {name!r} is not a name')
        full = f'{prefix}.{name}' if prefix else name
        if isinstance(value, dict):
            _flatten(full, value, out, where)
        elif value is None or (isinstance(value, list) and any(
                isinstance(item, (dict, list)) or item is None for item in value)):
            raise ParamsError(f'{where}: {full}: {value!r} is not a parameter value')
        else:
            out[full] = value


def _node_sections(document: Mapping, namespace: str, where: str,
                   out: List[Tuple[str, Dict[str, object]]]) -> None:
    for key, value in document.items():
        if not isinstance(key, str) or not key:
            raise ParamsError(f'{where}: node key {key!r} is not a name')
        if key.startswith(PARAMS_KEY):
            if not namespace:
                raise ParamsError(f'{where}: {PARAMS_KEY} with no node name above it')
            if not isinstance(value, dict):
                raise ParamsError(f'{where}: {namespace}: {PARAMS_KEY} must be a map of '
                                  'parameters')
            values: Dict[str, object] = {}
            _flatten('', value, values, f'{where}: {namespace}')
            out.append((namespace, values))
        elif isinstance(value, dict):
            _node_sections(value, f'{namespace}/{key}' if namespace else key, where, out)
        else:
            raise ParamsError(f'{where}: {key}: a node key needs a map holding '
                              f'{PARAMS_KEY}')


def load_file(path: str) -> List[Tuple[str, Dict[str, object]]]:
    """A parameters file's (node key, parameters) sections in file order; ParamsError in one
    line when it is not one (not YAML, no map, a section without ros__parameters)."""
    try:
        with open(path, 'rb') as stream:
            data = stream.read((1 << 20) + 1)
    except OSError as error:
        raise ParamsError(f'{path}: {error.strerror}') from None
    if len(data) > 1 << 20:
        raise ParamsError(f'{path}: over 1 MiB: not a parameters file')
    try:
        text = data.decode('utf-8')
        for event in yaml.parse(text):
            if isinstance(event, yaml.AliasEvent):
                raise ParamsError(f'{path}: YAML aliases are not read by ROS '
                                  f'(line {event.start_mark.line + 1})')
        document = yaml.safe_load(text)
    except (UnicodeDecodeError, yaml.YAMLError) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise ParamsError(f'{path}: not YAML ({reason})') from None
    if not isinstance(document, dict):
        raise ParamsError(f'{path}: not a ROS parameters file (its top level is not a map of '
                          'node names)')
    sections: List[Tuple[str, Dict[str, object]]] = []
    _node_sections(document, '', path, sections)
    return sections


def parse_override(rule: str) -> Tuple[str, str, object]:
    """A `-p` rule, `name:=value` or `node:name:=value`: (node key, name, value); the value
    read as YAML, as rcl does."""
    head, separator, text = rule.partition(':=')
    if not separator:
        raise ParamsError(f'-p {rule}: expected name:=value')
    node, colon, name = head.rpartition(':')
    if not _TOKEN.fullmatch(name.replace('.', '_')) or (colon and not node):
        raise ParamsError(f'-p {rule}: {name!r} is not a parameter name')
    try:
        value = yaml.safe_load(text) if text else ''
    except yaml.YAMLError:
        raise ParamsError(f'-p {rule}: {text!r} is not a YAML value') from None
    if isinstance(value, dict) or value is None:
        raise ParamsError(f'-p {rule}: {text!r} is not a parameter value')
    return (node if colon else '/**'), name, value


class ParameterTable:
    """Parameters files and overrides in command-line order, as rcl keeps them."""

    def __init__(self) -> None:
        self._keys: Dict[str, Dict[str, object]] = {}
        self._origins: Dict[str, str] = {}

    def add(self, key: str, values: Mapping[str, object], origin: str) -> None:
        """Parameters for a node key (later values of a name replace earlier ones)."""
        self._keys.setdefault(key, {}).update(values)
        self._origins.setdefault(key, origin)

    def add_file(self, path: str) -> None:
        """Every section of a parameters file."""
        for key, values in load_file(path):
            self.add(key, values, path)

    def add_override(self, rule: str) -> None:
        """One `-p` rule."""
        key, name, value = parse_override(rule)
        self.add(key, {name: value}, f'-p {rule}')

    @classmethod
    def of(cls, files: Iterable[str] = (), overrides: Iterable[str] = ()) -> 'ParameterTable':
        """The files, then the overrides (as a launch gives them: files first)."""
        table = cls()
        for path in files:
            table.add_file(path)
        for rule in overrides:
            table.add_override(rule)
        return table

    def for_node(self, node_fqn: str) -> Dict[str, object]:
        """The parameters rclpy gives the node of that fully qualified name."""
        merged: Dict[str, object] = {}
        for key, values in self._keys.items():
            if node_matches(key, node_fqn):
                merged.update(values)
        return merged

    def check(self, schema: Mapping[str, Sequence[str]], namespace: str = '',
              nodes: Optional[Sequence[str]] = None) -> None:
        """ParamsError naming the nearest valid name when a key applies to no node of the
        schema (node name -> its parameters; () when not known) in the namespace, or a
        parameter none of the nodes it applies to declares. nodes: only the keys that apply
        to one of these are checked for their parameters (default: every key)."""
        space = '/' + namespace.strip('/') if namespace.strip('/') else ''
        for key, values in self._keys.items():
            applies = [name for name in schema if node_matches(key, f'{space}/{name}')]
            if not applies:
                tail = key.rsplit('/', 1)[-1]
                near = difflib.get_close_matches(tail, list(schema), 1)
                hint = f' (did you mean {key[:len(key) - len(tail)]}{near[0]}?)' if near \
                    else f' (nodes: {", ".join(schema)})'
                raise ParamsError(f'{self._origins[key]}: {key} names no node of the loop'
                                  f'{f" in namespace {space}" if space else ""}{hint}')
            if (nodes is not None and not set(applies) & set(nodes)) or \
                    not all(schema[name] for name in applies):
                continue  # not a node checked here, or one whose parameters are not known
            known = {parameter for name in applies for parameter in schema[name]}
            known.update(ROS_OWN_PARAMETERS)
            for parameter in values:  # for several nodes: one of them declares it
                if parameter in known:
                    continue
                near = difflib.get_close_matches(parameter, sorted(known), 1)
                hint = f' (did you mean {near[0]}?)' if near else ''
                raise ParamsError(f'{self._origins[key]}: {key}: {", ".join(applies)} has no '
                                  f'parameter {parameter!r}{hint}')


def node_schema(path: str) -> Dict[str, Tuple[str, ...]]:
    """Each node's parameters (node name -> names), from config/uwr.yaml (path): it holds
    every declared parameter of every node (test_config_file_mirrors_every_declared_default)."""
    return {key.rsplit('/', 1)[-1]: tuple(values) for key, values in load_file(path)}
