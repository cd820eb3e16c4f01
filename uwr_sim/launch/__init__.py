"""uwr_closed_loop: the node set started, supervised and stopped as processes."""
