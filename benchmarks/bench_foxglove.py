"""Benchmark: what watching the loop in Foxglove costs it.

The realtime loop at 100 Hz and at 1 kHz through uwr_closed_loop, each twice in the same
run: alone, then with uwr_foxglove beside it and one WebSocket client subscribed to every
topic (the tests' client, test/foxglove_client.py) reading all the run: both up, and the
client's subscriptions live, before the loop starts.
Figure: the sim's state->command p99 with the client over the p99 without it (target
<= 1.2x); the loop nodes run under SCHED_FIFO where the OS permits (the Foxglove server
never does), as on the robot. Also what the client received.
Usage: python benchmarks/bench_foxglove.py [--quick] [--json] [--domain-id N]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from typing import Tuple

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'test'))
from bench_ros import closed_loop, fifo_refusal, markdown_row  # noqa: E402
from foxglove_client import FoxgloveClient, served_port  # noqa: E402 (the tests' client)

from uwr_msgs_json.contract import ALL_TOPICS, DIAGNOSTICS  # noqa: E402
from uwr_msgs_json.processes import stop_processes  # noqa: E402
from uwr_msgs_json.ros.executables import find_executable  # noqa: E402


def _serve(domain_id: int, log_path: str) -> Tuple[subprocess.Popen, FoxgloveClient]:
    """uwr_foxglove on the domain, and a client on it subscribed to every topic, its
    subscriptions live (it has received the server's own report on /diagnostics)."""
    with open(log_path, 'w') as log:
        server = subprocess.Popen(
            [find_executable('uwr_foxglove', interpreter_first=True), '--ros-args', '-p',
             'port:=0'], stdout=log, stderr=subprocess.STDOUT,
            env=dict(os.environ, ROS_DOMAIN_ID=str(domain_id)))
    client = None
    try:
        client = FoxgloveClient(served_port(log_path, server, 60.0))
        if not client.wait(lambda: len(client.channels) >= len(ALL_TOPICS), 60.0):
            raise RuntimeError(f'uwr_foxglove advertised {sorted(client.topics())} only')
        client.subscribe(sorted(client.topics()))
        if not client.wait(lambda: client.count(DIAGNOSTICS.name) > 0, 60.0):
            raise RuntimeError('the client got no report of uwr_foxglove in 60 s')
        return server, client
    except BaseException:
        if client is not None:
            client.close()
        stop_processes({'uwr_foxglove': server}, timeout=20.0)
        raise


def loop(domain_id: int, period: float, duration: float, priority: int, folder: str,
         watched: bool) -> dict:
    """One realtime run; the sim's latency figures (and the client's counts when watched:
    uwr_foxglove and the client are up and subscribed before the loop starts)."""
    out = os.path.join(folder, f'{period}-{watched}')
    if not watched:
        return closed_loop(domain_id, 'realtime', duration, period, priority, (), out)
    server, client = _serve(domain_id, os.path.join(folder, f'{period}-uwr_foxglove.log'))
    try:
        before = sum(len(kept) for kept in client.messages.values())
        figures = closed_loop(domain_id, 'realtime', duration, period, priority, (), out)
        received = sum(len(kept) for kept in client.messages.values()) - before
        topics = sum(1 for kept in client.messages.values() if kept)
    finally:
        client.close()
        stop_processes({'uwr_foxglove': server}, timeout=20.0)
    return figures | {'received': received, 'topics': topics}


def measure(quick: bool, domain_id: int) -> dict:
    """Both rates, alone then watched; the p99 ratios."""
    priority = 50 if fifo_refusal() is None else 0  # as on the robot, where permitted
    figures = {'machine': f'{platform.machine()}, {os.cpu_count()} cores, Python '
                          f'{platform.python_version()}', 'priority': priority, 'quick': quick}
    rates = {'100hz': (0.01, 3.0 if quick else 30.0)}
    if not quick:
        rates['1khz'] = (0.001, 20.0)
    with tempfile.TemporaryDirectory() as folder:
        for name, (period, duration) in rates.items():
            alone = loop(domain_id, period, duration, priority, folder, False)
            watched = loop(domain_id + 1, period, duration, priority, folder, True)
            figures[name] = {'seconds': duration, 'alone': alone, 'watched': watched,
                             'p99_ratio': watched['latency_p99_s'] / alone['latency_p99_s']}
    return figures


def rows(figures: dict) -> list:
    """Markdown rows: figure | value | in-run baseline | ratio | target | met."""
    found = []
    for name, label in (('100hz', '100 Hz'), ('1khz', '1 kHz')):
        if name in figures:
            rate = figures[name]
            found.append(markdown_row(
                f'Foxglove: realtime {label} state→command p99 with uwr_foxglove and a client '
                f'on every topic ({rate["watched"]["received"]:.0f} messages to it)',
                f'{rate["watched"]["latency_p99_s"] * 1e3:.2f} ms',
                f'without it {rate["alone"]["latency_p99_s"] * 1e3:.2f} ms', rate['p99_ratio'],
                '{:.2f}×', '≤ 1.2×', rate['p99_ratio'] <= 1.2))
    return found


def main() -> None:
    """Print the figures as a markdown table (or JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='100 Hz only, 3 s runs (CI)')
    parser.add_argument('--json', action='store_true', help='print JSON')
    parser.add_argument('--domain-id', type=int, default=70, help='first of 2 domain ids')
    args = parser.parse_args()
    from uwr_msgs_json.ros.environment import discovery_environment
    os.environ.update(discovery_environment(os.environ))
    figures = measure(args.quick, args.domain_id)
    if args.json:
        print(json.dumps(figures, indent=2, sort_keys=True))
    else:
        print(f'machine: {figures["machine"]}, loop nodes at SCHED_FIFO '
              f'{figures["priority"]}' if figures['priority'] else
              f'machine: {figures["machine"]}, normal scheduling')
        print('| figure | value | in-run baseline | ratio | target | met |')
        print('|---|---:|---:|---:|---:|:---:|')
        print('\n'.join(rows(figures)))


if __name__ == '__main__':
    main()
