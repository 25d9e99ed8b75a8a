"""The life cycle every fednpg node shares: init, spin until done, one-line errors, clean exit.

A node class sets ``self.done = True`` when its work is over, and ``self.failure`` to a
one-line reason if it must stop on an error; ``close()``, if it has one, runs after a normal
finish (e.g. to wait until its last samples are acknowledged). Exit codes: 0 done, 2 bad
configuration or failure (one line on stderr), 130 stopped by a signal (SIGINT, SIGTERM) or a shutdown.
"""
from __future__ import annotations

import functools
import signal
import sys
from collections import Counter
from typing import Callable

import rclpy
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from . import qos
from .checks import ConfigError, ParamDoc
from .params import Spec
from .signals import note_stops, restore
from .signing import Signer, Verifier

# the parameters every fednpg node declares
SHARED_PARAMS: dict[str, Spec] = {
    "global_topic": (qos.GLOBAL_TOPIC, ParamDoc("the server's broadcast topic (theta, y, line-search probes)")),
    "keys_dir": ("", ParamDoc("directory with this node's private key and the public keys it verifies "
                              "(fednpg keys init)")),
    "allow_unsigned": (False, ParamDoc("without keys_dir: run unauthenticated, messages neither signed nor "
                                       "verified")),
    "run_id": ("", ParamDoc("this federation's run id (fednpg run and fednpg init write one): a validly signed "
                            "message of another run is refused ('': not checked)")),
    "recorder_node": ("", ParamDoc("fully qualified name of the recorder node the first round waits for, e.g. "
                                   "/fednpg_recorder ('': none)")),
}


def subscriber_nodes(node: Node, topic: str) -> Counter:
    """The fully qualified names of the nodes subscribing to ``topic``, one count per
    subscription: a recorder is told by its name, not by being one more reader (a monitor such
    as ``ros2 topic hz`` is one too)."""
    return Counter(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in node.get_subscriptions_info_by_topic(topic))


def run_node(make_node: Callable[[], Node], prog: str, argv: list[str] | None = None,
             errors: tuple[type[BaseException], ...] = (), poll_s: float = 0.1) -> int:
    """A stop signal ends the spin loop between callbacks (exit 130): never inside one, so a
    checkpoint, a metrics row or a reply is never cut short, and rclpy's context stays up for
    the callback to finish (rclpy's own handlers, which shut it down at once, are off). Asked
    again a second or more later (``note_stops``), it stops at once, in a long callback too."""
    stops, previous = note_stops()
    code, node = 0, None
    try:
        try:
            rclpy.init(args=argv if argv is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
        except (_rclpy.RCLError, _rclpy.UnknownROSArgsError) as err:  # a malformed --ros-args
            raise ConfigError(f"cannot start ROS: {type(err).__name__}: {str(err).split(', at ')[0]}") from None
        node = make_node()
        while rclpy.ok() and not node.done and not stops:
            rclpy.spin_once(node, timeout_sec=poll_s)
        if stops:
            raise KeyboardInterrupt(signal.Signals(stops[0]).name)
        if getattr(node, "failure", None):
            raise ConfigError(node.failure)
        if hasattr(node, "close"):
            node.close()
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    except Exception as err:
        if stops:
            code = 130  # stopped while starting or closing: whatever failed after the stop
        elif isinstance(err, (ConfigError, InvalidParameterTypeException, *errors)):
            print(f"{prog}: error: {err}", file=sys.stderr)
            code = 2
        else:
            raise
    finally:
        try:
            try:
                if node is not None:
                    node.destroy_node()
            finally:
                rclpy.try_shutdown()
        except KeyboardInterrupt:  # asked again while tearing down: a stop, not a traceback
            code = 130
        finally:
            restore(previous)
    return code


def guarded(callback: Callable) -> Callable:
    """A subscription or timer callback that cannot take its node down: whatever a message
    makes it raise is logged in one line (as a bug: the checks should have caught it) and the
    node goes on. Programming errors still show, with their type and message."""
    @functools.wraps(callback)
    def run(self, *args, **kwargs):
        try:
            return callback(self, *args, **kwargs)
        except Exception as err:  # noqa: BLE001 - the node must outlive any one message
            self.get_logger().error(f"{callback.__name__} failed, message dropped: {type(err).__name__}: {err}")
            return None
    return run


def keys(node: Node, me: str, peers: list[str]) -> tuple[Signer | None, Verifier | None]:
    """This node's signer and its peers' verifier, from the ``keys_dir`` parameter. Without
    keys a node refuses to start unless ``allow_unsigned`` says so (and then warns)."""
    keys_dir, run = node.get_parameter("keys_dir").value, node.get_parameter("run_id").value
    if keys_dir:
        return Signer.load(keys_dir, me, run), Verifier.load(keys_dir, peers, run)
    if not node.get_parameter("allow_unsigned").value:
        raise ConfigError("no keys_dir: messages are signed (fednpg keys init DIR, then -p keys_dir:=DIR), "
                          "or set allow_unsigned:=true to run unauthenticated")
    node.get_logger().warning("allow_unsigned: messages are neither signed nor verified; anything on this "
                              "ROS domain can forge them")
    return None, None
