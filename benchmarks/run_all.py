"""Every benchmark of the project, and the one table of figures docs/performance.md keeps.

Runs bench_offline, bench_ros, bench_bag, bench_station and bench_foxglove (each prints its
figures next to a baseline measured in the same run) and the RNPC-vs-NMPC tracking comparison
under eq. (29), then renders one markdown table: figure, value, in-run baseline, ratio,
target, met.
Usage: benchmarks/run_all [--quick] [--json FILE] [--write-docs] [--domain-id N]
"""

import argparse
import datetime
import json
import os
import platform
import signal
import subprocess
import sys
import time
from typing import List

from bench_foxglove import rows as foxglove_rows
from bench_ros import both_realtime_sets, estop_rows, watchdog_rows
from bench_ros import markdown_row as _row
import venv_guard  # noqa: F401 - before the rest: without uwr, one line, not a traceback

HERE = os.path.dirname(os.path.abspath(__file__))
TABLE_FILE = os.path.join(os.path.dirname(HERE), 'docs', 'performance.md')
START, END = '<!-- bench-all:start -->', '<!-- bench-all:end -->'


#: How long one benchmark script may take [s], quick and full; past it, its stacks are shown.
BUDGET_S = {True: 300.0, False: 3600.0}


def _run(script: str, quick: bool, *extra: str) -> dict:
    command = [sys.executable, os.path.join(HERE, script), '--json', *extra]
    if quick:
        command.append('--quick')
    # A session of its own, so a stuck one is stopped with everything it started; with
    # PYTHONFAULTHANDLER, SIGABRT makes each of its Python processes print its stacks.
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True,
                               env=dict(os.environ, PYTHONFAULTHANDLER='1'))
    started = time.monotonic()
    try:
        output, errors = process.communicate(timeout=BUDGET_S[quick])
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGABRT)
        try:
            output, errors = process.communicate(timeout=10.0)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            output, errors = process.communicate()
        raise RuntimeError(f'{script} did not end within {BUDGET_S[quick]:.0f} s; where it '
                           f'was:\n{errors.strip()[-6000:]}') from None
    if process.returncode != 0:
        raise RuntimeError(f'{script} failed: {errors.strip()[-12000:]}')
    print(f'run_all: {script} took {time.monotonic() - started:.1f} s', file=sys.stderr)
    return json.loads(output)


def tracking(quick: bool) -> dict:
    """RMS under eq. (29): RNPC (h = 1 s and 0.1 s) against NMPC, same run."""
    from uwr_control.controllers import ControllerSettings
    from uwr_sim.closed_loop import ExperimentConfig, PlantConfig, run_experiment
    duration = 5.0 if quick else 20.0

    def rms(**settings) -> float:
        return run_experiment(ExperimentConfig(
            plant=PlantConfig(scenario='paper'), duration=duration,
            controller=ControllerSettings(**settings))).metrics['rms_error_m']
    return {'duration_s': duration, 'nmpc': rms(controller='nmpc'), 'rnpc': rms(),
            'rnpc_h_0_1': rms(h=0.1)}


def measure(quick: bool, domain_id: int) -> dict:
    """All figures, keyed by benchmark."""
    return {'offline': _run('bench_offline.py', quick),
            'ros': _run('bench_ros.py', quick, '--domain-id', str(domain_id)),
            'bag': _run('bench_bag.py', quick, '--domain-id', str(domain_id + 4)),
            'station': _run('bench_station.py', quick, '--domain-id', str(domain_id + 6)),
            'foxglove': _run('bench_foxglove.py', quick, '--domain-id', str(domain_id + 10)),
            'tracking': tracking(quick),
            'date': datetime.date.today().isoformat(), 'quick': quick,
            'machine': f'{platform.machine()}, {os.cpu_count()} cores, '
                       f'{platform.python_implementation()} {platform.python_version()}'}


def table(f: dict) -> str:
    """The table of every figure."""
    off, ros, bag, station, track = (f['offline'], f['ros'], f['bag'], f['station'],
                                     f['tracking'])
    rnpc_us = off['controllers']['rnpc']['us_per_step']
    nmpc_us = off['controllers']['nmpc']['us_per_step']
    ping = ros['ping_pong']
    lock = ros['lockstep']
    rec, base = bag['recorder'], bag['baseline_counter']
    decode = bag['decode']
    srt, slock = station['realtime_100hz'], station['lockstep']
    batch = off['batch']
    rows: List[str] = [
        '| figure | value | in-run baseline | ratio | target | met |',
        '|---|---:|---:|---:|---:|:---:|',
        _row('RNPC compute per control step', f'{rnpc_us:.2f} µs',
             f'no-op call {off["baseline_noop_call_us"]:.3f} µs',
             rnpc_us / off['baseline_noop_call_us'], '{:.0f}×', '≤ 10 µs', rnpc_us <= 10.0),
        _row('NMPC solve per control step (IPOPT, 20 intervals)', f'{nmpc_us / 1000:.2f} ms',
             f'RNPC {rnpc_us:.2f} µs', nmpc_us / rnpc_us, '{:.0f}×',
             'RNPC ≥ 100× cheaper', nmpc_us / rnpc_us >= 100.0),
        _row(f'RMS under eq. (29), RNPC h = 1 s ({track["duration_s"]:.0f} s)',
             f'{track["rnpc"] * 1e3:.2f} mm', f'NMPC {track["nmpc"] * 1e3:.3f} mm',
             track['rnpc'] / track['nmpc'], '{:.1f}×', '≤ 1.5× NMPC',
             track['rnpc'] <= 1.5 * track['nmpc']),
        _row('RMS under eq. (29), RNPC h = 0.1 s', f'{track["rnpc_h_0_1"] * 1e3:.3f} mm',
             f'NMPC {track["nmpc"] * 1e3:.3f} mm', track['rnpc_h_0_1'] / track['nmpc'],
             '{:.2f}×', '≤ 1.5× NMPC', track['rnpc_h_0_1'] <= 1.5 * track['nmpc']),
        _row('offline closed loop (eq. 29, 10 RK4 sub-steps)',
             f'{off["closed_loop_steps_per_s"]:.0f} steps/s', '', None, '', '< 0.5 s per '
             '20 s run', off['closed_loop_20s_100hz_10_substeps_s'] < 0.5),
        _row(f'batch Monte Carlo ({batch["runs"]} runs, time-varying draws)',
             f'{batch["steps_per_s"] / 1e6:.2f} M steps/s',
             f'scalar loop {off["closed_loop_steps_per_s"]:.0f} steps/s',
             batch['ratio_to_scalar_loop'], '{:.0f}×', '≥ 1 M steps/s',
             batch['steps_per_s'] >= 1e6),
        _row('ROS lockstep control steps/s (3 node processes)', f'{lock["steps_per_s"]:.0f}',
             f'ping-pong {ping["round_trips_per_s"]:.0f} round trips/s',
             lock['steps_per_s'] / ping['round_trips_per_s'], '{:.2f}', '≥ 0.5',
             lock['steps_per_s'] >= 0.5 * ping['round_trips_per_s']),
    ]
    rows += both_realtime_sets(ros)
    rows.extend(estop_rows(ros))
    rows.extend(watchdog_rows(ros))
    rows += [
        _row('recorder, state-sized msg/s with zero loss',
             f'{rec["sustained_msgs_per_s"]:.0f}',
             f'bare subscriber {base["sustained_msgs_per_s"]:.0f}',
             rec['sustained_msgs_per_s'] / base['sustained_msgs_per_s']
             if base['sustained_msgs_per_s'] else None, '{:.1f}×', '≥ 20 000 msg/s',
             rec['sustained_msgs_per_s'] >= 20_000),
        _row('recorder CPU per 1000 messages',
             f'{rec["cpu_s_per_1000_msgs"] * 1e3:.0f} ms',
             f'bare subscriber {base["cpu_s_per_1000_msgs"] * 1e3:.0f} ms'
             if base['cpu_s_per_1000_msgs'] else '', None, '', '', None),
        _row("bag analysis decode (the nodes' validating decoders)",
             f'{decode["analysis_msgs_per_s"] / 1e3:.0f} k msg/s',
             f'rosbags {decode["rosbags_msgs_per_s"] / 1e3:.0f} k msg/s',
             decode['ratio_analysis'], '{:.1f}×', '≥ 1×', decode['ratio_analysis'] >= 1.0),
        _row('numpy columnar decode, every field (uwr_bag.decode)',
             f'{decode["columnar_msgs_per_s"] / 1e6:.2f} M msg/s',
             f'rosbags {decode["rosbags_msgs_per_s"] / 1e3:.0f} k msg/s',
             decode['ratio_columnar'], '{:.1f}×', '≥ 10×', decode['ratio_columnar'] >= 10.0),
        _row('uwr_identify, 20 s 100 Hz bag: read + fit',
             f'{bag["identification"]["identify_s"]:.2f} s',
             f'reading it alone {bag["identification"]["read_s"]:.2f} s',
             bag['identification']['ratio_to_read'], '{:.1f}×', '< 2 s',
             bag['identification']['identify_s'] < 2.0),
        _row('station: state→command p50 through bridge + emulator',
             f'{srt["station_latency_p50_s"] * 1e3:.2f} ms',
             f'sim node {srt["sim_latency_p50_s"] * 1e3:.2f} ms', srt['ratio_p50'], '{:.2f}×',
             '≤ 2×', srt['ratio_p50'] <= 2.0),
        _row('station: lockstep steps/s through the bridge',
             f'{slock["bridge_steps_per_s"]:.0f}', f'sim node {slock["sim_steps_per_s"]:.0f}',
             slock['ratio'], '{:.2f}×', '', None),
        *foxglove_rows(f['foxglove']),
    ]
    mode = ' (quick versions)' if f['quick'] else ''
    return '\n'.join([f'Measured {f["date"]} on {f["machine"]}{mode} by '
                      '`benchmarks/run_all`; every ratio is against the baseline measured in '
                      'the same run.', '', *rows])


def write_table(text: str, path: str = TABLE_FILE) -> None:
    """Replace the table between the bench-all markers of docs/performance.md."""
    with open(path) as stream:
        content = stream.read()
    if START not in content or END not in content:
        raise RuntimeError(f'{path}: no {START} ... {END} block')
    head, rest = content.split(START, 1)
    _, tail = rest.split(END, 1)
    with open(path, 'w') as stream:
        stream.write(f'{head}{START}\n{text}\n{END}{tail}')


def main() -> int:
    """Run everything, print the table; optionally store JSON and update the docs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='the short versions (CI)')
    parser.add_argument('--json', metavar='FILE', help='also write every figure here')
    parser.add_argument('--write-docs', action='store_true',
                        help='replace the table in docs/performance.md')
    parser.add_argument('--domain-id', type=int, default=60, help='first of 12 domain ids')
    args = parser.parse_args()
    figures = measure(args.quick, args.domain_id)
    text = table(figures)
    if args.json:
        with open(args.json, 'w') as stream:
            json.dump(figures, stream, indent=2, sort_keys=True)
    if args.write_docs:
        write_table(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
