"""A run's record: metrics.json, run.json, the bag's analysis and plot, the summary line,
what is printed."""

import json
import os
import sys
from typing import Dict, Optional

from uwr_control.loop_log import LoopLog
from uwr_msgs_json import contract
from uwr_sim.launch.monitor import Monitor
from uwr_sim.launch.plan import DONE_DIAGNOSTIC, PROGRAM, RunPlan

__all__ = ['RunEnded', 'run_summary', 'write_report', 'print_result']


class RunEnded(Exception):
    """The run ended before its end (a signal, a timeout, a node that exited): what ended
    it, and the report of what ran (None when no step was answered)."""

    def __init__(self, cause: BaseException, result: Optional[dict]) -> None:
        """cause: KeyboardInterrupt (a signal) or the RuntimeError that ended the run."""
        super().__init__(str(cause))
        self.cause = cause
        self.result = result


def run_summary(plan: 'RunPlan', result: dict) -> str:
    """The run in one line: steps answered of those planned, time disarmed, e-stops,
    watchdog trips and, in realtime, the plant's state -> command p99 and missed commands."""
    control = result['diagnostics'].get(contract.DIAGNOSTIC_NAMES['uwr_controller_node'], {})
    parts = [f'{result["metrics"]["steps"]} of {plan.steps} steps answered',
             f'disarmed {float(control.get("disarmed_s", 0.0)):.1f} s',
             f'e-stops {control.get("estops", 0)}',
             f'watchdog trips {control.get("trips", 0)}']
    plant = result['diagnostics'].get(DONE_DIAGNOSTIC[plan.args.plant], {})
    if not plan.lockstep and 'latency_p99_s' in plant:
        parts.append(f'state -> command p99 {float(plant["latency_p99_s"]) * 1e3:.2f} ms')
    if not plan.lockstep and plant:
        parts.append(f'missed commands {plant.get("missed_commands", 0)}')  # (counted once)
    return '; '.join(parts)


def write_report(plan: RunPlan, monitor: 'Monitor', log: LoopLog, codes: Dict[str, int],
                 executables: Dict[str, str], ended: str = 'complete') -> dict:
    """The run's metrics and record, written to metrics.json and run.json in --out; ended
    says what ended it ('complete': its planned end)."""
    args = plan.args
    monitor.drain()
    if not log.answered(plan.origin_ns, plan.end_ns):
        raise RuntimeError(f'no state sample of the run got a command (overloaded?); see '
                           f'{plan.logs}')
    metrics = log.metrics(plan.origin_ns, plan.end_ns)
    result = {'metrics': metrics, 'mode': args.mode, 'controller': plan.controller,
              'control_period_s': plan.period_ns * 1e-9,
              'exit_codes': codes, 'executables': executables, 'parameters': plan.overrides,
              'diagnostics': monitor.diagnostics, 'params_files': list(plan.params_files),
              'duplicates': log.duplicates, 'plant': args.plant, 'ended': ended,
              'steps_planned': plan.steps, 'parameter_changes': monitor.parameter_changes}
    result['summary'] = run_summary(plan, result)
    if not plan.lockstep:  # the path started once the loop was closed, not before
        result.update(path_origin_ns=plan.origin_ns, loop_closed_ns=plan.loop_closed_ns)
    stats = os.path.join(args.out, 'station_stats.json')
    if args.plant == 'bridge' and os.path.isfile(stats):
        with open(stats) as stream:
            result['station'] = json.load(stream)
    if plan.record:
        result.update(_analyze_bag(plan.bag, None if args.no_plot else os.path.abspath(
            os.path.join(args.out, 'closed_loop.png'))))
        result['latest'] = _link_latest(args.out, plan.bag)
    with open(os.path.join(args.out, 'metrics.json'), 'w') as stream:
        json.dump(metrics, stream, indent=2, sort_keys=True)
    with open(os.path.join(args.out, 'run.json'), 'w') as stream:
        json.dump(result, stream, indent=2, sort_keys=True)
    return result


def _link_latest(out: str, bag: str) -> Optional[str]:
    """out/latest, a link to the bag just recorded (relative; replaced at once): the path
    the bag tools take for the newest run, on the tenth run too. None when out/latest is
    something else than a link (it is left alone)."""
    link = os.path.join(out, 'latest')
    if os.path.lexists(link) and not os.path.islink(link):
        return None
    temporary = f'{link}.{os.getpid()}'
    os.symlink(os.path.relpath(bag, out), temporary)
    os.replace(temporary, link)
    return os.path.abspath(link)


def _analyze_bag(bag: str, plot: Optional[str]) -> dict:
    """The bag's own metrics and (plot: to that file) plot, as uwr_analyze makes them, or why
    they could not be made."""
    from uwr_bag.analysis import load_loop, loop_metrics, plot_loop
    try:
        record = load_loop(bag)
        result = {'bag': bag, 'bag_metrics': loop_metrics(record),
                  'bag_complete': record.complete, 'bag_messages': record.counts}
        if plot is not None:
            result['plot'] = plot_loop(record, plot, f'{record.controller}: ROS 2 closed loop, '
                                                     f'{record.steps} samples from the bag')
        return result
    except ValueError as error:
        return {'bag': bag, 'bag_error': str(error)}


def print_result(result: dict) -> bool:
    """Print the bag's path, the metrics (stdout), the summary and the plot's path; False
    when the bag could not be analysed (said on stderr)."""
    if 'bag' in result:
        print(f'{PROGRAM}: bag: {result["bag"]}', file=sys.stderr)
    print(json.dumps(result['metrics'], sort_keys=True))
    sys.stdout.flush()
    complete = result['ended'] == 'complete' and \
        result['metrics']['steps'] >= result['steps_planned']
    print(f'{PROGRAM}: {"summary" if complete else "warning: incomplete run"}: '
          f'{result["summary"]}', file=sys.stderr)
    if 'plot' in result:
        print(f'{PROGRAM}: plot: {result["plot"]}', file=sys.stderr)
    elif 'bag_error' in result:
        print(f'{PROGRAM}: error: the bag could not be analysed: {result["bag_error"]}',
              file=sys.stderr)
        return False
    return True
