"""Where the processes find the package's config files and their discovery settings."""

import os
from typing import Dict

__all__ = ['config_file', 'discovery_environment']


def config_file(name: str) -> str:
    """config/<name> of the source tree, else of the installed package's share; ValueError
    when neither has it."""
    source_tree = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    here = os.path.join(source_tree, 'config', name)
    if os.path.isfile(here):
        return here
    from ament_index_python.packages import get_package_share_directory
    try:
        return os.path.join(get_package_share_directory('uwr'), 'config', name)
    except (LookupError, ValueError, OSError) as error:
        raise ValueError(f'no config/{name} beside the source and no installed uwr package '
                         f'({error})') from None



def discovery_environment(env: Dict[str, str]) -> Dict[str, str]:
    """env with the discovery settings of the uwr processes, where it has none of its own:
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and config/fastdds.xml as the Fast DDS profile
    (announcements every 0.5 s: a participant started next to running ones is found in
    about that, not in their 3 s default period)."""
    env = dict(env)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if 'FASTRTPS_DEFAULT_PROFILES_FILE' not in env:
        try:
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = config_file('fastdds.xml')
        except ValueError:
            pass  # an install without it: Fast DDS's defaults
    return env
