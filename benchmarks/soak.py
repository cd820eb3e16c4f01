"""Soak: a long lockstep run with recording; memory of every node, loss, metrics.

Runs uwr_closed_loop (sim, trajectory, controller and recorder processes) for --duration s
of simulated time (3600 s = 360 000 steps at 100 Hz for the full soak), samples the RSS of
every node every --sample s once a tenth of the steps is done (before that: start-up), then
checks: RSS growth over those samples below 5 % for every node; every message the nodes
published is in the bag; the metrics equal the offline run. Prints the figures (or JSON)
with the run's folder (its bag and logs, kept: --out, or a new temporary folder); exit code
1 if one fails.
Usage: python benchmarks/soak.py [--duration S] [--json] [--write-docs] [--domain-id N]
       [--out DIR]
"""

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from typing import Dict, List, Optional

import venv_guard  # noqa: F401 - before the rest: without uwr, one line, not a traceback

# isort: split

from uwr_msgs_json.ros.executables import find_executable

DOCS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'docs',
                    'reliability.md')
START, END = '<!-- soak:start -->', '<!-- soak:end -->'
NODES = ('uwr_sim_node', 'uwr_trajectory_node', 'uwr_controller_node', 'uwr_recorder')
GROWTH_LIMIT = 0.05
#: The launcher's progress line: `uwr_closed_loop: lockstep rnpc: 200/2000 steps`.
PROGRESS = re.compile(r': (\d+)/(\d+) steps$')


def _children(pid: int) -> Dict[str, int]:
    """name -> pid of the launcher's node processes."""
    found = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as stream:
                parent = int(stream.read().rsplit(')', 1)[1].split()[1])
            with open(f'/proc/{entry}/cmdline', 'rb') as stream:
                command = stream.read().split(b'\0')
        except OSError:
            continue
        if parent != pid:
            continue
        for name in NODES:
            if any(part.endswith(name.encode()) for part in command[:2]):
                found[name] = int(entry)
    return found


def _rss_bytes(pid: int) -> int:
    with open(f'/proc/{pid}/status') as stream:
        for line in stream:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) * 1024
    return 0


def growth(samples: List[int]) -> Optional[float]:
    """Relative RSS growth over the samples (taken after warm-up): mean of the last tenth
    over the first tenth; None with under 10 samples (nothing to judge)."""
    if len(samples) < 10:
        return None
    tenth = max(1, len(samples) // 10)
    first = sum(samples[:tenth]) / tenth
    last = sum(samples[-tenth:]) / tenth
    return last / first - 1.0


def _watch_progress(stream, lines: List[str], warm: threading.Event) -> None:
    """Keep the launcher's stderr; set warm once it reports a tenth of the steps done (the
    nodes imported, matched and running: what the RSS grows by before is start-up)."""
    for line in stream:
        lines.append(line)
        found = PROGRESS.search(line)
        if found and int(found.group(1)) * 10 >= int(found.group(2)) > 0:
            warm.set()


def soak(duration: float, domain_id: int, sample_s: float, out: Optional[str] = None,
         growth_limit: float = GROWTH_LIMIT) -> dict:
    """Run into out (a new temporary folder if None) and measure."""
    from uwr_bag.analysis import published_and_recorded
    from uwr_sim.closed_loop import ExperimentConfig, run_experiment
    out = out or tempfile.mkdtemp(prefix='uwr_soak_')
    launcher = find_executable('uwr_closed_loop', interpreter_first=True)
    started = time.monotonic()
    process = subprocess.Popen([launcher, '--duration', str(duration), '--out', out,
                                '--no-plot', '--domain-id', str(domain_id)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    errors: List[str] = []
    warm = threading.Event()
    watcher = threading.Thread(target=_watch_progress, args=(process.stderr, errors, warm),
                               daemon=True)
    watcher.start()
    rss: Dict[str, List[int]] = {name: [] for name in NODES}
    while process.poll() is None:
        if warm.is_set():
            for name, pid in _children(process.pid).items():
                try:
                    rss[name].append(_rss_bytes(pid))
                except OSError:
                    pass
        time.sleep(sample_s)
    process.stdout.read()
    watcher.join(10.0)
    wall = time.monotonic() - started
    if process.returncode != 0:
        raise RuntimeError(f'uwr_closed_loop exited {process.returncode}: '
                           f'{"".join(errors)[-800:]}')
    with open(os.path.join(out, 'run.json')) as stream:
        run = json.load(stream)
    counts = published_and_recorded(run['bag'], NODES[:3])
    lost = {topic: published - recorded for topic, (published, recorded) in counts.items()}
    offline = run_experiment(ExperimentConfig(duration=duration)).metrics
    equal = all(abs(run['metrics'][key] - value) <= 1e-9 * max(1.0, abs(value))
                for key, value in offline.items())
    growths = {name: growth(samples) for name, samples in rss.items()}
    figures = {
        'machine': f'{platform.machine()}, {os.cpu_count()} cores, Python '
                   f'{platform.python_version()}',
        'date': time.strftime('%Y-%m-%d', time.gmtime()),
        'duration_s': duration, 'steps': run['metrics']['steps'], 'wall_s': wall,
        'rss_mb': {name: {'first': samples[0] / 2**20 if samples else None,
                          'last': samples[-1] / 2**20 if samples else None,
                          'samples': len(samples)} for name, samples in rss.items()},
        'rss_growth': growths, 'lost': lost, 'messages': {t: c[1] for t, c in counts.items()},
        'metrics': run['metrics'], 'metrics_equal_offline': equal,
        'bag': run['bag'], 'out': out, 'growth_limit': growth_limit,
    }
    figures['passed'] = (equal and not any(lost.values()) and all(
        value is not None and value < growth_limit for value in growths.values()))
    return figures


def _grouped(count: int) -> str:
    return f'{count:,}'.replace(',', ' ')


def docs_block(figures: dict) -> str:
    """The soak block of docs/reliability.md (between its soak markers)."""
    messages = sum(figures['messages'].values())
    lost = sum(figures['lost'].values())
    samples = max(row['samples'] for row in figures['rss_mb'].values())
    equal = 'equal' if figures['metrics_equal_offline'] else 'differ from'
    head = (
        f'Measured {figures["date"]} (`benchmarks/soak.py --duration '
        f'{figures["duration_s"]:g} --write-docs`, {figures["machine"]}): '
        f'{_grouped(figures["steps"])} lockstep steps ({figures["duration_s"]:g} s of simulated '
        f'time at 100 Hz) with recording in {figures["wall_s"]:.0f} s of wall time; '
        f"**{_grouped(lost)} of {_grouped(messages)} messages lost** (every node's own publish "
        f'count against the bag, per topic); metrics {equal} the offline run (RMS '
        f'{figures["metrics"]["rms_error_m"] * 1e3:.3f} mm); RSS after warm-up, first → last '
        f'({samples} samples):')
    lines = [textwrap.fill(head, 92, break_on_hyphens=False), '',
             '| node | RSS [MB] | growth | target |', '|---|---:|---:|---:|']
    for name in NODES:
        row, value = figures['rss_mb'][name], figures['rss_growth'][name]
        lines.append(f'| {name} | {row["first"]:.1f} → {row["last"]:.1f} | '
                     f'{value * 100:+.2f} % | < {figures["growth_limit"] * 100:g} % |')
    return '\n'.join(lines)


def write_docs(figures: dict, path: str = DOCS) -> None:
    """Replace the soak block of docs/reliability.md."""
    with open(path) as stream:
        text = stream.read()
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    with open(path, 'w') as stream:
        stream.write(f'{head}{START}\n{docs_block(figures)}\n{END}{tail}')


def main() -> int:
    """Run the soak and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=3600.0,
                        help='simulated time [s] (3600: the full soak)')
    parser.add_argument('--sample', type=float, default=2.0, help='RSS sampling period [s]')
    parser.add_argument('--growth-limit', type=float, default=GROWTH_LIMIT,
                        help='largest RSS growth after warm-up that passes (0.05; a short '
                             "run is mostly warm-up: every publisher's history of 5000 "
                             'samples fills over its first 5000 steps)')
    parser.add_argument('--json', action='store_true', help='print JSON')
    parser.add_argument('--write-docs', action='store_true',
                        help="replace the soak block of docs/reliability.md (a passed run's)")
    parser.add_argument('--domain-id', type=int, default=90)
    parser.add_argument('--out', metavar='DIR',
                        help='folder for the run (bag, logs); default: a new temporary one')
    args = parser.parse_args()
    figures = soak(args.duration, args.domain_id, args.sample, args.out, args.growth_limit)
    if args.write_docs and figures['passed']:
        write_docs(figures)
    if args.json:
        print(json.dumps(figures, indent=2, sort_keys=True))
    else:
        print(f'{figures["steps"]} lockstep steps ({figures["duration_s"]:.0f} s simulated) in '
              f'{figures["wall_s"]:.0f} s; metrics equal offline: '
              f'{figures["metrics_equal_offline"]}; lost: {sum(figures["lost"].values())} of '
              f'{sum(figures["messages"].values())} messages')
        for name, growth_value in figures['rss_growth'].items():
            row = figures['rss_mb'][name]
            print(f'  {name}: RSS {row["first"]:.1f} -> {row["last"]:.1f} MB after warm-up, '
                  f'growth {growth_value:+.1%} ({row["samples"]} samples)')
        print(f'bag and logs: {figures["out"]}')
        print('passed' if figures['passed'] else 'FAILED')
    return 0 if figures['passed'] else 1


if __name__ == '__main__':
    sys.exit(main())
