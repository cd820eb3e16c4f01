"""Where the package's executables are: beside the running program, in the install the
ament index knows, beside the interpreter, on PATH (no rclpy: the tests' helper uses it)."""

import os
import shutil
import sys

__all__ = ['find_executable']


def find_executable(name: str, program: str = 'uwr', interpreter_first: bool = False) -> str:
    """The path of one of the package's executables, from the same install as the caller.

    Looked for beside the running program (lib/uwr of an install space, or a venv's bin),
    then in lib/uwr of the uwr package the ament index knows (`ros2 run uwr ...` or `colcon
    test` after sourcing), then beside the interpreter, then on PATH; interpreter_first (the
    suite, the benchmarks: the venv running them) puts the interpreter's folder first.
    ValueError naming the places when it is nowhere.
    """
    places = [os.path.dirname(os.path.realpath(sys.argv[0]))] if sys.argv and sys.argv[0] \
        else []
    try:
        from ament_index_python.packages import get_package_prefix
        places.append(os.path.join(get_package_prefix('uwr'), 'lib', 'uwr'))
    except (ImportError, LookupError, ValueError, OSError):  # no ament index: a venv
        pass
    interpreter = os.path.dirname(sys.executable)
    places = [interpreter, *places] if interpreter_first else [*places, interpreter]
    for place in places:
        path = os.path.join(place, name)
        if os.path.isfile(path) and os.access(path, os.X_OK):
            return path
    found = shutil.which(name)
    if found is None:
        raise ValueError(f'cannot find the executable {name} (not beside {program}, not in '
                         'lib/uwr of an installed uwr - source install/setup.bash - nor '
                         'on PATH)')
    return found
