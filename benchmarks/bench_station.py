"""Benchmark: the loop through uwr_station_bridge + uwr_station_emulator next to uwr_sim_node.

Both loops run in the same invocation through uwr_closed_loop (no recording). Realtime at
100 Hz: state->command round trip p50/p99 — for the sim node as it measures it (state
published -> its command received), for the station as the emulator measures it (state frame
sent -> its command frame received: TCP, bridge, DDS, controller and back). Lockstep: control
steps per second as the sim node or the bridge reports them.
Usage: python benchmarks/bench_station.py [--quick] [--json] [--domain-id N]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile

import venv_guard  # noqa: F401 - before the rest: without uwr, one line, not a traceback

# isort: split

from uwr_msgs_json.ros.executables import find_executable


def run(plant: str, mode: str, duration: float, domain_id: int, folder: str) -> dict:
    """One uwr_closed_loop run; its run.json."""
    out = os.path.join(folder, f'{plant}-{mode}')
    launcher = find_executable('uwr_closed_loop', interpreter_first=True)
    done = subprocess.run([launcher, '--plant', plant, '--arm', '--mode', mode, '--duration',
                           str(duration), '--out', out, '--quiet', '--no-record',
                           '--domain-id', str(domain_id)],
                          capture_output=True, text=True, timeout=600)
    if done.returncode != 0:  # say why: the launcher's error and the end of each node's log
        logs = os.path.join(out, 'logs')
        tails = [f'--- {name}:\n' + open(os.path.join(logs, name)).read()[-1500:]
                 for name in sorted(os.listdir(logs))] if os.path.isdir(logs) else []
        raise RuntimeError(f'uwr_closed_loop --plant {plant} --mode {mode} exited '
                           f'{done.returncode}: {done.stderr.strip()}\n' + '\n'.join(tails))
    with open(os.path.join(out, 'run.json')) as stream:
        return json.load(stream)


def _plant_values(result: dict) -> dict:
    from uwr_msgs_json.contract import DIAGNOSTIC_NAMES
    name = DIAGNOSTIC_NAMES['uwr_sim_node' if result['plant'] == 'sim' else 'uwr_station_bridge']
    return result['diagnostics'].get(name, {})


def measure(quick: bool, domain_id: int) -> dict:
    """Every figure of this benchmark."""
    realtime_s = 3.0 if quick else 30.0
    lockstep_s = 1.0 if quick else 20.0
    figures = {'machine': f'{platform.machine()}, {os.cpu_count()} cores, Python '
                          f'{platform.python_version()}'}
    with tempfile.TemporaryDirectory() as folder:
        sim = run('sim', 'realtime', realtime_s, domain_id, folder)
        bridge = run('bridge', 'realtime', realtime_s, domain_id + 1, folder)
        sim_values, station = _plant_values(sim), bridge['station']
        figures['realtime_100hz'] = {
            'seconds': realtime_s,
            'sim_latency_p50_s': float(sim_values['latency_p50_s']),
            'sim_latency_p99_s': float(sim_values['latency_p99_s']),
            'station_latency_p50_s': station['latency_p50_s'],
            'station_latency_p99_s': station['latency_p99_s'],
            'bridge_latency_p50_s': float(_plant_values(bridge)['latency_p50_s']),
            'ratio_p50': station['latency_p50_s'] / float(sim_values['latency_p50_s']),
            'sim_rms_error_m': sim['metrics']['rms_error_m'],
            'station_rms_error_m': bridge['metrics']['rms_error_m'],
            'station_failsafe_trips': station['failsafe_trips']}
        sim = run('sim', 'lockstep', lockstep_s, domain_id + 2, folder)
        bridge = run('bridge', 'lockstep', lockstep_s, domain_id + 3, folder)
        sim_rate = float(_plant_values(sim)['steps_per_s'])
        bridge_rate = float(_plant_values(bridge)['steps_per_s'])
        figures['lockstep'] = {'seconds': lockstep_s, 'sim_steps_per_s': sim_rate,
                               'bridge_steps_per_s': bridge_rate,
                               'ratio': bridge_rate / sim_rate,
                               'metrics_equal': sim['metrics'] == bridge['metrics']}
    return figures


def main() -> None:
    """Run and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='short runs (CI)')
    parser.add_argument('--json', action='store_true', help='print JSON')
    parser.add_argument('--domain-id', type=int, default=80, help='first of 4 domain ids')
    args = parser.parse_args()
    figures = measure(args.quick, args.domain_id)
    if args.json:
        print(json.dumps(figures, indent=2))
        return
    rt, ls = figures['realtime_100hz'], figures['lockstep']
    print(f'realtime 100 Hz, {rt["seconds"]:.0f} s: state->command p50/p99 sim '
          f'{rt["sim_latency_p50_s"] * 1e3:.2f}/{rt["sim_latency_p99_s"] * 1e3:.2f} ms, '
          f'station {rt["station_latency_p50_s"] * 1e3:.2f}/'
          f'{rt["station_latency_p99_s"] * 1e3:.2f} ms -> p50 ratio {rt["ratio_p50"]:.2f}; '
          f'RMS sim {rt["sim_rms_error_m"] * 1e3:.3f} mm, station '
          f'{rt["station_rms_error_m"] * 1e3:.3f} mm')
    print(f'lockstep, {ls["seconds"]:.0f} s: sim {ls["sim_steps_per_s"]:.0f} steps/s, bridge '
          f'{ls["bridge_steps_per_s"]:.0f} steps/s -> ratio {ls["ratio"]:.2f}; metrics equal: '
          f'{ls["metrics_equal"]}')
    print(f'machine: {figures["machine"]}')


if __name__ == '__main__':
    sys.exit(main())
