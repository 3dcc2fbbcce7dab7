"""The ``ros-node`` and ``ros-interfaces`` subcommands; :func:`register` adds them to a CLI.

``oacmab ros-node CONFIG [--ros-args ...]`` runs the node until Ctrl-C or SIGTERM;
``oacmab ros-interfaces`` builds and installs ``oacmab_interfaces`` (:mod:`.build`).
User mistakes raise :class:`~oacmab.errors.UserError` (one line, exit 2).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from ..errors import UserError

__all__ = ["main", "register", "run_node"]

_EXTRA = "pip install 'oacmab[ros]'"


def run_node(config: str, ros_args: Sequence[str] = ()) -> int:
    """Run the node of the settings file ``config`` until shutdown; the exit status."""
    from .build import interfaces_installed
    from .environment import ros_environment
    from .settings import load_settings

    settings = load_settings(config)
    ros_environment()
    try:
        import rclpy
        from rclpy.executors import ExternalShutdownException
    except ModuleNotFoundError as exc:
        raise UserError(f"the ROS 2 node needs rclpy ({exc.name} is missing): {_EXTRA}") from None
    if not interfaces_installed():
        raise UserError(
            "the node's interfaces (oacmab_interfaces) are not installed: run "
            "`oacmab ros-interfaces` (needs cmake and a C/C++ compiler)"
        )
    from .node import OacmabNode

    rclpy.init(args=["oacmab-ros-node", *ros_args])
    try:
        node = OacmabNode(settings)
    except BaseException:
        rclpy.try_shutdown()
        raise
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # A SIGINT/SIGTERM shuts the context down from rclpy's signal handler; if that lands
        # between the executor's check and its next wait set, rclpy raises an RCLError
        # ("the given context is not valid") instead of ExternalShutdownException: a clean
        # stop all the same. Anything raised while the context is still up is a real error.
        if rclpy.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _ros_node(args: argparse.Namespace) -> int:
    ros_args = list(args.ros_args)
    if ros_args and ros_args[0] != "--ros-args":
        raise UserError(f"unexpected argument {ros_args[0]!r} (ROS arguments follow --ros-args)")
    return run_node(args.config, ros_args)


def _ros_interfaces(args: argparse.Namespace) -> int:
    from .build import build_interfaces

    prefix = build_interfaces(args.prefix, jobs=args.jobs)
    print(f"oacmab_interfaces installed in {prefix}")
    return 0


def register(sub: Any) -> None:
    """Add ``ros-node`` and ``ros-interfaces`` to the subparsers ``sub``."""
    p = sub.add_parser(
        "ros-node",
        help="run the ROS 2 node, the lander side of a mission",
        description="Run the ROS 2 node of the settings file CONFIG (embedded: the agent in "
        "the node; bridged: an `oacmab serve` mission). Needs the ros extra and the "
        "interfaces built by `oacmab ros-interfaces`.",
    )
    p.add_argument("config", metavar="CONFIG", help="the node's settings file (TOML)")
    p.add_argument(
        "ros_args",
        nargs=argparse.REMAINDER,
        metavar="--ros-args ...",
        help="ROS arguments: -p NAME:=VALUE overrides a parameter, -r remaps a name",
    )
    p.set_defaults(handler=_ros_node)
    q = sub.add_parser(
        "ros-interfaces",
        help="build and install the ROS 2 node's messages and services",
        description="Build oacmab_interfaces (msg and srv files shipped with oacmab) with "
        "ament_cmake and rosidl from the ROS 2 wheels, and install it into this Python "
        "environment. Needs cmake and a C/C++ compiler.",
    )
    q.add_argument("--prefix", default=None, help="install prefix (default: sys.prefix)")
    q.add_argument("--jobs", type=int, default=2, help="parallel compile jobs (default 2)")
    q.set_defaults(handler=_ros_interfaces)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m oacmab.ros CONFIG [--ros-args ...]``: exit status 2 and one line
    ``oacmab: error: ...`` on a user mistake, as the ``oacmab`` command."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        if not args or args[0].startswith("-"):
            raise UserError("usage: python -m oacmab.ros CONFIG [--ros-args ...]")
        return _ros_node(argparse.Namespace(config=args[0], ros_args=args[1:]))
    except UserError as exc:
        print(f"oacmab: error: {exc}", file=sys.stderr)
        return 2
