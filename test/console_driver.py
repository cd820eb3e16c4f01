"""Run one console script's entry point on many argument lists in this one process.

Usage: python console_driver.py PROGRAM < CASES.json  — standard input holds a list of
argument lists. For each, in order: the entry point setup.py names for PROGRAM runs with
sys.argv = [PROGRAM, *arguments], as the installed script would, and one JSON line gives its
exit code, its stdout and stderr, and the process's peak resident memory after it [KiB].
One process for many runs: a test of a dozen inputs pays the interpreter's start once.
"""

import contextlib
import importlib.metadata
import io
import json
import resource
import sys
import traceback


def main() -> int:
    """Run every case and print one JSON line each."""
    program = sys.argv[1]
    entry = next(point for point in importlib.metadata.entry_points(group='console_scripts')
                 if point.name == program).load()
    cases = json.load(sys.stdin)
    for arguments in cases:
        out, err = io.StringIO(), io.StringIO()
        sys.argv = [program, *arguments]
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = entry()
            except SystemExit as done:
                code = done.code
            except BaseException:  # noqa: B902 - a traceback is this case's result, not ours
                code = 'traceback'
                err.write(traceback.format_exc())
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(json.dumps({'arguments': arguments, 'code': code, 'stdout': out.getvalue(),
                          'stderr': err.getvalue(), 'peak_kib': peak}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
