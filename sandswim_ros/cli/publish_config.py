"""``sandswim publish-config``: publish a run configuration on /sandswim/run_config (latched)."""
from __future__ import annotations

from ._common import add_config_arg


def register(sub) -> None:
    p = sub.add_parser("publish-config",
                       help="publish the run configuration on /sandswim/run_config until Ctrl-C",
                       description="Publish the run configuration (CONTRACT §5, validated) once "
                                   "on /sandswim/run_config (transient-local, so late joiners "
                                   "get it) and keep it available until Ctrl-C. `sandswim run` "
                                   "does this itself; the launch file starts this node. Standard "
                                   "ROS arguments follow --ros-args.")
    add_config_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from sandswim_core.config import load_config
    from sandswim_ros.graph import publish_run_config
    from sandswim_ros.node_util import init_ros, run_nodes

    cfg = load_config(args.config)
    init_ros()
    run_nodes([publish_run_config(cfg.to_yaml())])
    return 0
