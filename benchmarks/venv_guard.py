"""Imported first by every benchmark script: under a Python without uwr (the system's, say)
the script ends in one line naming the interpreter to use, and exit code 2, not a
ModuleNotFoundError traceback."""

import importlib.util
import os
import sys

if importlib.util.find_spec('uwr_msgs_json') is None:
    print(f'{os.path.basename(sys.argv[0])}: error: uwr is not installed for {sys.executable}; '
          'run it with .venv/bin/python (./scripts/setup_venv makes .venv)', file=sys.stderr)
    sys.exit(2)
