"""A recorded closed loop, from its bag: the trace, the metrics of uwr_experiment, plots.

Samples are joined by stamp: a state sample, the command answering it (watchdog zero
commands answer none and are left out), the controller status for it, the thruster state
at it, and the reference at it (the recorded point at that time, interpolated between the
recorded point-0 samples when no point falls on it exactly; where no reference was recorded,
the one the controller status says it used).
"""

from dataclasses import dataclass, field
import json
from typing import Dict, Iterable, List, Optional, Sequence

import numpy as np

from uwr_bag.decode import decode_columns
from uwr_bag.errors import BagError
from uwr_bag.reader import BagReader, check_intact
from uwr_control.metrics import tracking_metrics
from uwr_msgs_json import contract
from uwr_msgs_json.contract import TRACE_COLUMNS
from uwr_msgs_json.dependencies import pyplot

__all__ = ['LoopRecord', 'load_loop', 'loop_metrics', 'write_csv', 'plot_loop',
           'ANALYSIS_FIELDS', 'published_and_recorded']

#: Fields decoded per topic (header stamps always).
ANALYSIS_FIELDS = {
    contract.STATE.name: ['header', 'pose.pose.position.x', 'twist.twist.linear.x'],
    contract.COMMAND.name: ['header', 'velocity'],
    contract.THRUSTER_STATE.name: ['header', 'velocity', 'effort'],  # effort: F_T before 0.2
    contract.THRUST.name: ['header', 'wrench.force.x'],
    contract.REFERENCE.name: ['header', 'points[0].positions', 'points[0].velocities',
                              'points[0].accelerations'],
}
STATUS_COLUMNS = ('u', 'u_c', 'u_s', 's', 'bound')


@dataclass
class LoopRecord:
    """The answered samples of a recorded loop, column by column (SI units)."""

    columns: Dict[str, np.ndarray]
    controller: str
    counts: Dict[str, int]
    complete: bool
    problems: List[str] = field(default_factory=list)
    unanswered: int = 0

    @property
    def steps(self) -> int:
        """Number of answered samples."""
        return len(self.columns['t'])


def _stamps(columns) -> np.ndarray:
    return (columns['header.stamp.sec'].astype(np.int64) * 1_000_000_000
            + columns['header.stamp.nanosec'].astype(np.int64))


def _first_by_stamp(stamps: np.ndarray):
    """Indices of the first message of each stamp, ordered by stamp."""
    unique, first = np.unique(stamps, return_index=True)
    return unique, first


def _decode(reader_messages: Dict[str, list], topic: str) -> Optional[dict]:
    messages = reader_messages.get(topic)
    if not messages:
        return None
    try:
        return decode_columns(contract.TOPICS[topic].type_name, messages,
                              ANALYSIS_FIELDS[topic])
    except BagError as error:
        raise BagError(f'{topic}: {error}') from None


def loop_topic_names(names: Iterable[str]) -> Dict[str, str]:
    """The bag names of the contract's topics (canonical name -> bag name), for a loop in
    any namespace: the one holding <namespace>/uwr/state (the root namespace if several)."""
    names = set(names)
    suffix = contract.STATE.name
    spaces = sorted(name[:-len(suffix)] for name in names if name.endswith(suffix))
    space = '' if not spaces or '' in spaces else spaces[0]
    return {spec.name: space + spec.name for spec in contract.TOPICS.values()
            if space + spec.name in names}


def load_loop(path: str) -> LoopRecord:
    """Read a bag (whole or cut short) into the answered samples of its loop (a loop in a
    namespace too: its topics are read under their contract names)."""
    reader = BagReader(path)
    canonical = {bag: name for name, bag in loop_topic_names(reader.scan().topics).items()}
    by_topic: Dict[str, list] = {}
    types: Dict[str, str] = {}
    for message in reader.messages():
        topic = canonical.get(message.topic, message.topic)
        by_topic.setdefault(topic, []).append(message.data)
        types[topic] = message.type
    for topic, expected in ((spec.name, spec.type_name) for spec in contract.TOPICS.values()):
        if topic in types and types[topic] != expected:
            raise BagError(f'{path}: {topic} is {types[topic]}, not {expected}')
    check_intact(reader)
    counts = {topic: len(messages) for topic, messages in by_topic.items()}
    state = _decode(by_topic, contract.STATE.name)
    command = _decode(by_topic, contract.COMMAND.name)
    if state is None or command is None:
        raise BagError(f'{path}: no closed loop recorded (needs {contract.STATE.name} and '
                       f'{contract.COMMAND.name})')
    state_stamps, state_rows = _first_by_stamp(_stamps(state))
    answers = command['header.frame_id'] != contract.WATCHDOG_FRAME_ID
    command_stamps = _stamps(command)[answers]
    omega_refs = command['velocity'][answers, 0]
    command_stamps, command_rows = _first_by_stamp(command_stamps)
    answered, in_state, in_command = np.intersect1d(state_stamps, command_stamps,
                                                    assume_unique=True, return_indices=True)
    if len(answered) == 0:
        raise BagError(f'{path}: no state sample has a command answering it')
    rows = state_rows[in_state]
    columns = {
        't': answered * 1e-9,
        'x': state['pose.pose.position.x'][rows],
        'xdot': state['twist.twist.linear.x'][rows],
        'omega_ref': omega_refs[command_rows[in_command]],
    }
    columns.update(_thruster_columns(_decode(by_topic, contract.THRUSTER_STATE.name),
                                     _decode(by_topic, contract.THRUST.name), answered))
    columns.update(_reference_columns(_decode(by_topic, contract.REFERENCE.name), answered))
    status, controller = _status_columns(by_topic.get(contract.CONTROLLER_STATUS.name, []),
                                         answered)
    for name in ('x_d', 'xdot_d', 'xddot_d'):  # the reference the controller used, if unrecorded
        missing = np.isnan(columns[name])
        columns[name][missing] = status.pop('used_' + name)[missing]
    columns.update(status)
    columns = {name: columns[name] for name in TRACE_COLUMNS}
    return LoopRecord(columns=columns, controller=controller, counts=counts,
                      complete=reader.complete and not reader.problems,
                      problems=reader.problems, unanswered=len(state_stamps) - len(answered))


def _nan(count: int) -> np.ndarray:
    return np.full(count, np.nan)


def _at_answered(columns: Optional[dict], field: str, answered: np.ndarray) -> np.ndarray:
    """A field's value (a sequence's first element) at each answered stamp; NaN where the
    topic has no message of that stamp."""
    values = _nan(len(answered))
    if columns is None or (columns[field].ndim == 2 and columns[field].shape[1] == 0):
        return values
    stamps, rows = _first_by_stamp(_stamps(columns))
    where = np.searchsorted(stamps, answered)
    found = (where < len(stamps)) & (stamps[np.minimum(where, len(stamps) - 1)] == answered)
    column = columns[field] if columns[field].ndim == 1 else columns[field][:, 0]
    values[found] = column[rows[where[found]]]
    return values


def _thruster_columns(thruster: Optional[dict], thrust: Optional[dict],
                      answered: np.ndarray) -> dict:
    # F_T is on /uwr/thruster/thrust; bags recorded before 0.2 kept it in the joint's effort
    force = (_at_answered(thrust, 'wrench.force.x', answered) if thrust is not None
             else _at_answered(thruster, 'effort', answered))
    return {'omega': _at_answered(thruster, 'velocity', answered), 'thrust_force': force}


def _reference_columns(reference: Optional[dict], answered: np.ndarray) -> dict:
    names = ('x_d', 'xdot_d', 'xddot_d')
    if reference is None:
        return {name: _nan(len(answered)) for name in names}
    stamps, rows = _first_by_stamp(_stamps(reference))
    sources = ('points[0].positions', 'points[0].velocities', 'points[0].accelerations')
    out = {}
    for name, source in zip(names, sources):
        values = np.interp(answered, stamps, reference[source][rows, 0])
        values[(answered < stamps[0]) | (answered > stamps[-1])] = np.nan
        out[name] = values
    return out


def _status_columns(messages: list, answered: np.ndarray):
    from uwr_bag.msgdefs import typestore
    from uwr_msgs_json.status import decode_status
    store = typestore()
    names = (*STATUS_COLUMNS, 'x_d', 'xdot_d', 'xddot_d')
    columns = {name: _nan(len(answered)) for name in names}
    saturated = np.zeros(len(answered), dtype=bool)
    index = {int(stamp): i for i, stamp in enumerate(answered.tolist())}
    controller = ''
    seen = set()
    for data in messages:
        try:
            status = decode_status(store.deserialize_cdr(data, 'std_msgs/msg/String').data)
        except ValueError:
            continue
        row = index.get(status['stamp_ns'])
        if row is None or row in seen:
            continue
        seen.add(row)
        controller = status['controller']
        for name in names:
            columns[name][row] = status[name]
        saturated[row] = status['saturated']
    columns['saturated'] = saturated
    for name in ('x_d', 'xdot_d', 'xddot_d'):
        columns['used_' + name] = columns.pop(name)
    return columns, controller


def loop_metrics(record: LoopRecord) -> dict:
    """The metrics of uwr_experiment --json, over the answered samples with a reference."""
    columns = record.columns
    known = ~np.isnan(columns['x_d'])
    if not known.any():
        raise BagError('no answered sample has a recorded reference')
    return tracking_metrics((columns['x'] - columns['x_d'])[known].tolist(),
                            columns['omega_ref'][known].tolist(),
                            columns['saturated'][known].tolist())


def write_csv(record: LoopRecord, path: str) -> str:
    """The trace as CSV, with the columns of uwr_experiment --trace."""
    import csv
    import os
    partial = path + '.partial'
    with open(partial, 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(TRACE_COLUMNS)
        arrays = [record.columns[name] for name in TRACE_COLUMNS]
        for row in zip(*(array.tolist() for array in arrays)):
            writer.writerow([repr(value) if isinstance(value, float) else int(value)
                             for value in row])
    os.replace(partial, path)
    return path


def plot_loop(record: LoopRecord, path: str, title: str = '') -> str:
    """A 4-panel PNG: tracking, error, command and thruster speed, controller internals."""
    plt = pyplot()
    c = record.columns
    t = c['t'] - c['t'][0]
    figure, axes = plt.subplots(4, 1, figsize=(8, 11), sharex=True)
    axes[0].plot(t, c['x_d'], 'k--', linewidth=1.2, label='reference $x_d$')
    axes[0].plot(t, c['x'], linewidth=1.0, label='position $x$')
    axes[0].set_ylabel('position [m]')
    axes[1].plot(t, 1000.0 * (c['x'] - c['x_d']), linewidth=1.0, label='$e = x - x_d$')
    axes[1].set_ylabel('tracking error [mm]')
    axes[2].plot(t, c['omega_ref'], linewidth=0.8, label=r'command $\Omega_{ref}$')
    axes[2].plot(t, c['omega'], linewidth=0.8, alpha=0.8, label=r'thruster $\Omega$')
    axes[2].set_ylabel('motor speed [rad/s]')
    axes[3].plot(t, c['u_c'], linewidth=0.8, label='$u_c$ (predictive)')
    axes[3].plot(t, c['u_s'], linewidth=0.8, label='$u_s$ (robust)')
    axes[3].set_ylabel(r'input $\Omega|\Omega|$ [rad$^2$/s$^2$]')
    axes[3].set_xlabel('time since the first sample [s]')
    for item in axes:
        item.grid(True, alpha=0.3)
        item.legend(loc='upper right', fontsize=8)
    state = '' if record.complete else ' (bag cut short)'
    axes[0].set_title(title or f'{record.controller or "controller"}: {record.steps} '
                               f'samples from the bag{state}')
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def summary(record: LoopRecord, metrics: dict) -> str:
    """A JSON report: metrics, counts per topic, completeness and problems."""
    return json.dumps({'metrics': metrics, 'controller': record.controller,
                       'messages': record.counts, 'complete': record.complete,
                       'problems': record.problems, 'unanswered_states': record.unanswered},
                      sort_keys=True)


def published_and_recorded(path: str, nodes: Sequence[str]) -> Dict[str, tuple]:
    """Per topic, (messages the nodes say they published, messages in the bag).

    Each node's last /diagnostics report (sent at its shutdown) carries `published <topic>`;
    /diagnostics itself counts each node's reports in the bag against its count plus the
    report carrying it.
    """
    from uwr_bag.msgdefs import typestore
    store = typestore()
    recorded: Dict[str, int] = {}
    published: Dict[str, Dict[str, int]] = {}
    reports: Dict[str, int] = {}
    for message in BagReader(path).messages():
        recorded[message.topic] = recorded.get(message.topic, 0) + 1
        if message.topic != contract.DIAGNOSTICS.name:
            continue
        for status in store.deserialize_cdr(message.data, message.type).status:
            if status.hardware_id not in nodes:
                continue
            reports[status.hardware_id] = reports.get(status.hardware_id, 0) + 1
            published[status.hardware_id] = {
                pair.key[len('published '):]: int(pair.value) for pair in status.values
                if pair.key.startswith('published ')}
    missing = sorted(set(nodes) - set(published))
    if missing:
        raise BagError(f'{path}: no report from {", ".join(missing)}')
    totals: Dict[str, int] = {}
    for node in nodes:
        for topic, count in published[node].items():
            totals[topic] = totals.get(topic, 0) + count
    diagnostics = sum(published[node].get(contract.DIAGNOSTICS.name, 0) + 1 for node in nodes)
    ours = sum(reports.values())
    result = {topic: (count, recorded.get(topic, 0)) for topic, count in totals.items()
              if topic != contract.DIAGNOSTICS.name}
    result[contract.DIAGNOSTICS.name] = (diagnostics, ours)
    return result
