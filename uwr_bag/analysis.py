"""A recorded closed loop, from its bag: the trace, the metrics of uwr_experiment, plots.

Samples are joined by stamp: a state sample, the command answering it (watchdog zero
commands answer none and are left out), the controller status for it, the thruster state
at it, and the reference at it (the recorded point at that time, interpolated between the
recorded point-0 samples when no point falls on it exactly; where no reference was recorded,
the one the controller status says it used).
"""

from dataclasses import dataclass, field
import json
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from uwr_bag.decode import decode_columns
from uwr_bag.errors import BagError
from uwr_bag.reader import BagReader, check_intact
from uwr_control.metrics import tracking_metrics
from uwr_msgs_json import cdr, contract
from uwr_msgs_json.contract import TRACE_COLUMNS
from uwr_msgs_json.dependencies import pyplot
from uwr_msgs_json.errors import ContractError

__all__ = ['LoopRecord', 'load_loop', 'loop_metrics', 'write_csv', 'plot_loop',
           'DECODERS', 'published_and_recorded']

#: Each topic's decoder: the nodes' own (uwr_msgs_json.cdr), so a message they refuse is
#: refused here too, and each field is read by the same rule (the thruster joint by name).
#: A sample becomes a row of floats; the stamp is the row's first value.
DECODERS = {
    contract.STATE.name: lambda data: cdr.decode_state(data),
    contract.COMMAND.name: lambda data: _answering(*cdr.decode_command(data)),
    contract.THRUSTER_STATE.name: lambda data: cdr.decode_thruster_state(data),
    contract.THRUST.name: lambda data: cdr.decode_thrust(data),
    contract.REFERENCE.name: lambda data: _point_zero(cdr.decode_reference(data)),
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
    refused: Dict[str, int] = field(default_factory=dict)  # topic -> messages the nodes refuse

    @property
    def steps(self) -> int:
        """Number of answered samples."""
        return len(self.columns['t'])


def _answering(command, frame_id: str):
    """A command that answers a state sample; None for a watchdog zero (it answers none)."""
    return None if frame_id in contract.ZERO_FRAME_IDS else command


def _point_zero(window):
    """The reference at the message's stamp: (stamp, x_d, xdot_d, xddot_d)."""
    return (window.stamp_ns, *window.points[0])


def _first_by_stamp(stamps: np.ndarray):
    """Indices of the first message of each stamp, ordered by stamp."""
    unique, first = np.unique(stamps, return_index=True)
    return unique, first


def _decode(reader_messages: Dict[str, list], topic: str,
            refused: Dict[str, int]) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """(stamps, values: a row per sample) of the topic's valid messages; None if it has none.
    The messages its decoder refuses are counted in refused[topic]."""
    decode = DECODERS[topic]
    stamps, rows = [], []
    for data in reader_messages.get(topic, ()):
        try:
            sample = decode(data)
        except ContractError:
            refused[topic] = refused.get(topic, 0) + 1
            continue
        if sample is not None:
            stamps.append(sample[0])
            rows.append(sample[1:])
    if not rows:
        return None
    return np.array(stamps, dtype=np.int64), np.array(rows, dtype=float)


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
    refused: Dict[str, int] = {}
    state = _decode(by_topic, contract.STATE.name, refused)
    command = _decode(by_topic, contract.COMMAND.name, refused)
    if state is None or command is None:
        raise BagError(f'{path}: no closed loop recorded (needs {contract.STATE.name} and '
                       f'{contract.COMMAND.name})')
    state_stamps, state_rows = _first_by_stamp(state[0])
    command_stamps, command_rows = _first_by_stamp(command[0])
    omega_refs = command[1][:, 0]
    answered, in_state, in_command = np.intersect1d(state_stamps, command_stamps,
                                                    assume_unique=True, return_indices=True)
    if len(answered) == 0:
        raise BagError(f'{path}: no state sample has a command answering it')
    rows = state_rows[in_state]
    columns = {
        't': answered * 1e-9,
        'x': state[1][rows, 0],
        'xdot': state[1][rows, 1],
        'omega_ref': omega_refs[command_rows[in_command]],
    }
    columns.update(_thruster_columns(by_topic, refused, answered))
    columns.update(_reference_columns(_decode(by_topic, contract.REFERENCE.name, refused),
                                      answered))
    status, controller = _status_columns(by_topic.get(contract.CONTROLLER_STATUS.name, []),
                                         answered, refused)
    for name in ('x_d', 'xdot_d', 'xddot_d'):  # the reference the controller used, if unrecorded
        missing = np.isnan(columns[name])
        columns[name][missing] = status.pop('used_' + name)[missing]
    columns.update(status)
    columns = {name: columns[name] for name in TRACE_COLUMNS}
    return LoopRecord(columns=columns, controller=controller, counts=counts,
                      complete=reader.complete and not reader.problems,
                      problems=reader.problems, unanswered=len(state_stamps) - len(answered),
                      refused=refused)


def _nan(count: int) -> np.ndarray:
    return np.full(count, np.nan)


def _at_answered(decoded: Optional[Tuple[np.ndarray, np.ndarray]],
                 answered: np.ndarray) -> np.ndarray:
    """A topic's value at each answered stamp; NaN where it has no message of that stamp."""
    values = _nan(len(answered))
    if decoded is None:
        return values
    stamps, rows = _first_by_stamp(decoded[0])
    where = np.searchsorted(stamps, answered)
    found = (where < len(stamps)) & (stamps[np.minimum(where, len(stamps) - 1)] == answered)
    values[found] = decoded[1][rows[where[found]], 0]
    return values


def _thruster_columns(by_topic: Dict[str, list], refused: Dict[str, int],
                      answered: np.ndarray) -> dict:
    thrust = _decode(by_topic, contract.THRUST.name, refused)
    if thrust is None and by_topic.get(contract.THRUSTER_STATE.name):
        thrust = _legacy_thrust(by_topic[contract.THRUSTER_STATE.name])
    return {'omega': _at_answered(_decode(by_topic, contract.THRUSTER_STATE.name, refused),
                                  answered),
            'thrust_force': _at_answered(thrust, answered)}


def _legacy_thrust(messages: list) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """F_T of bags recorded before 0.2, which kept it in the joint's effort (no decoder of
    the nodes reads it: they never see such messages)."""
    try:
        columns = decode_columns(contract.THRUSTER_STATE.type_name, messages,
                                 ['header', 'effort'])
    except BagError:  # a malformed message: the decoders refuse (and count) it as well
        return None
    if columns['effort'].ndim != 2 or columns['effort'].shape[1] == 0:
        return None
    stamps = (columns['header.stamp.sec'].astype(np.int64) * 1_000_000_000
              + columns['header.stamp.nanosec'].astype(np.int64))
    return stamps, columns['effort'][:, :1].astype(float)


def _reference_columns(reference: Optional[Tuple[np.ndarray, np.ndarray]],
                       answered: np.ndarray) -> dict:
    names = ('x_d', 'xdot_d', 'xddot_d')
    if reference is None:
        return {name: _nan(len(answered)) for name in names}
    stamps, rows = _first_by_stamp(reference[0])
    out = {}
    for column, name in enumerate(names):
        values = np.interp(answered, stamps, reference[1][rows, column])
        values[(answered < stamps[0]) | (answered > stamps[-1])] = np.nan
        out[name] = values
    return out


def _status_columns(messages: list, answered: np.ndarray, refused: Dict[str, int]):
    from uwr_msgs_json.cdr import decode_string
    from uwr_msgs_json.status import decode_status
    names = (*STATUS_COLUMNS, 'x_d', 'xdot_d', 'xddot_d')
    columns = {name: _nan(len(answered)) for name in names}
    saturated = np.zeros(len(answered), dtype=bool)
    index = {int(stamp): i for i, stamp in enumerate(answered.tolist())}
    controller = ''
    seen = set()
    for data in messages:
        try:
            status = decode_status(decode_string(data))
        except ValueError:  # (ContractError: malformed CDR or not the status document)
            topic = contract.CONTROLLER_STATUS.name
            refused[topic] = refused.get(topic, 0) + 1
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


#: Answered samples further apart than this many typical steps leave a gap in the plots.
GAP_STEPS = 3.0


def _gap_ends(t: np.ndarray) -> np.ndarray:
    """The index of the first sample after each gap of t."""
    if len(t) < 3:
        return np.array([], dtype=int)
    steps = np.diff(t)
    return np.nonzero(steps > GAP_STEPS * np.median(steps))[0] + 1


def sample_gaps(t: np.ndarray) -> List[Tuple[float, float]]:
    """(last sample before, first after) [s] of each span with no answered sample: a loop
    disarmed, stopped or starved for more than GAP_STEPS of its typical step."""
    return [(float(t[end - 1]), float(t[end])) for end in _gap_ends(t)]


def broken_at_gaps(t: np.ndarray, columns: Dict[str, np.ndarray]):
    """t and columns with a NaN row inside each gap (sample_gaps): a plotted line breaks
    there instead of drawing straight across it."""
    ends = _gap_ends(t)
    return (np.insert(t, ends, (t[ends - 1] + t[ends]) / 2),
            {name: np.insert(np.asarray(values, dtype=float), ends, np.nan)
             for name, values in columns.items()})


def plot_loop(record: LoopRecord, path: str, title: str = '') -> str:
    """A 4-panel PNG: tracking, error, command and thruster speed, controller internals;
    lines break at spans without answered samples, which are shaded (disarmed, stopped)."""
    plt = pyplot()
    since_first = record.columns['t'] - record.columns['t'][0]
    t, c = broken_at_gaps(since_first, {name: record.columns[name] for name in (
        'x', 'x_d', 'omega_ref', 'omega', 'u_c', 'u_s')})
    figure, axes = plt.subplots(4, 1, figsize=(8, 11), sharex=True)
    for number, (start, end) in enumerate(sample_gaps(since_first)):
        for index, item in enumerate(axes):
            item.axvspan(start, end, color='0.88', zorder=0,
                         label='no answered sample' if number == index == 0 else None)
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
    """A JSON report: metrics, counts per topic, completeness, problems, and the messages
    refused (per topic) as the nodes refuse them."""
    return json.dumps({'metrics': metrics, 'controller': record.controller,
                       'messages': record.counts, 'complete': record.complete,
                       'problems': record.problems, 'unanswered_states': record.unanswered,
                       'refused': record.refused}, sort_keys=True)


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
        try:
            statuses = store.deserialize_cdr(message.data, message.type).status
        except Exception as error:  # noqa: B902 - rosbags' SerdeError is no ValueError
            raise BagError(f'{path}: a {message.topic} message (log time '
                           f'{message.log_time_ns} ns) is malformed CDR '
                           f'({error.__class__.__name__})') from None
        for status in statuses:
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
