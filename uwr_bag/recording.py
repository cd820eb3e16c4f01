"""What uwr_recorder records and how it finds it: its parameters, beside the writer's."""

from dataclasses import dataclass
from typing import Tuple

from uwr_msgs_json import contract
from uwr_msgs_json.parameters import setting

__all__ = ['RecorderSettings']


@dataclass(frozen=True)
class RecorderSettings:
    """The recorder's own parameters (the bag's are WriterOptions)."""

    output: str = setting('', 'bag directory to create; empty: uwr_bag_<UTC date-time> in the '
                          'working directory', read_only=True)
    topics: Tuple[str, ...] = setting(tuple(contract.ALL_TOPICS), 'topics to record '
                                      '(default: every topic of the uwr contract)',
                                      read_only=True)
    all_topics: bool = setting(False, 'record every topic found in the graph', read_only=True)
    queue_depth: int = setting(1000, 'subscription history depth [messages]', 1, 1_000_000,
                               read_only=True)
    discovery_period: float = setting(0.5, 'graph polling period [s]', 0.01, 60.0,
                                      read_only=True)
