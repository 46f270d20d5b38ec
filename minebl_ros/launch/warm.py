"""A node process started ahead of need: imports its node module, then waits for a line on stdin.

``python -m minebl_ros.launch.warm minebl_ros.nodes.detector_node --ros-args ...`` pays Python's
start-up and the imports at once, then initialises rclpy with the node's arguments (parameter files
parsed) and creates its DDS participant under a hidden placeholder node (``_minebl_spare_<pid>``, no
topics, no services), so the other participants have discovered it long before it is needed. When
``go`` arrives on stdin it runs the module's ``main(argv)`` as ``python -m minebl_ros.nodes.detector_node
--ros-args ...`` would, in that context: the real node's endpoints are matched by participants that
already know it (endpoint discovery only, instead of participant discovery), so a restart from a spare
costs neither the imports nor discovery (figures: BENCHMARKS.md, restart after SIGKILL). End of stdin
without ``go`` (the supervisor stopped or died) exits 0. With ``--ready-fd FD`` it writes one byte to FD
once ready (Pipeline.spares_ready).
"""

from __future__ import annotations

import importlib
import os
import sys

from minebl_ros.core.errors import MineblError

GO = "go"


class WarmStartError(MineblError, ValueError):
    """The module named to start does not exist or has no main()."""


def main(argv: list[str] | None = None) -> int:
    try:
        return _run(sys.argv[1:] if argv is None else argv)
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group, spares included
        return 0


def _run(argv: list[str]) -> int:
    ready_fd = None
    if len(argv) >= 2 and argv[0] == "--ready-fd":
        ready_fd, argv = int(argv[1]), argv[2:]
    if not argv:
        raise WarmStartError("usage: python -m minebl_ros.launch.warm [--ready-fd FD] <module> [--ros-args ...]")
    module_name, node_args = argv[0], argv[1:]
    from minebl_ros.ros.runtime import die_with_supervisor

    die_with_supervisor()
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise WarmStartError(f"node module '{module_name}' cannot be imported: {exc}") from exc
    entry = getattr(module, "main", None)
    if entry is None:
        raise WarmStartError(f"node module '{module_name}' has no main()")
    from minebl_ros.ros import runtime

    runtime.hold_participant([module_name, *node_args])
    if ready_fd is not None:
        try:
            os.write(ready_fd, b"r")
        except BrokenPipeError:  # nobody asks any more (told to go at once)
            pass
        os.close(ready_fd)
    for line in sys.stdin:
        if line.strip() == GO:
            sys.argv = [module_name, *node_args]
            return int(entry([module_name, *node_args]) or 0)
    runtime.release_participant(shutdown=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
