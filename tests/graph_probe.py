"""A node that only watches the ROS graph: a line ``<epoch s> <n>`` each time the number of
publishers on the global topic changes. Behind a partition it shows when DDS dropped the
server (the participant lease ran out) and when discovery found it again, apart from what
the federation made of it. Run as a script (``netns.py NS graph_probe.py``)."""
from __future__ import annotations

import sys
import time

from rclpy.node import Node

from msgs_adapter import qos
from msgs_adapter.node_main import run_node

LOOK_S = 0.05


class GraphProbe(Node):
    def __init__(self) -> None:
        super().__init__("fednpg_graph_probe")
        self.done, self.seen = False, -1
        self.create_timer(LOOK_S, self._look)

    def _look(self) -> None:
        n = self.count_publishers(qos.GLOBAL_TOPIC)
        if n != self.seen:
            self.seen = n
            print(f"{time.time():.3f} {n}", flush=True)


if __name__ == "__main__":
    sys.exit(run_node(GraphProbe, "graph_probe"))
