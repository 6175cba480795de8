"""What every WIM node shares: parameters with descriptors, health counters, the
``/diagnostics`` status, and a ``main`` that shuts down cleanly on SIGINT/SIGTERM.
Imports rclpy: the nodes use it, the cores never do.

Node policy (all three nodes, `GuardedNode`): a bad message never kills a node. It
is logged (throttled), counted by reason, reported on ``/diagnostics``, and the node
goes on; an exception no callback expected is handled the same way, by `guard`.
"""

from __future__ import annotations

import sys
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from wim_msgs_py.errors import RecordError, WimError
from wim_msgs_py.records import HealthStatus, SiteInfo

LOG_THROTTLE_S = 5.0
MAX_BLOCK_S = 10.0  # a live block holding more than this much time is refused (memory)


class SiteChangeError(RecordError):
    """A site description of another ``site_id`` than the one a node serves."""


def refuse_site_change(current: SiteInfo | None, new: SiteInfo) -> None:
    """A node serves one site: a description with another ``site_id`` mid-stream is
    refused (``SiteChangeError``), not believed (it would re-cut the stream of a
    site with another's channels and heads). Restart the node for another site."""
    if current is not None and new.site_id != current.site_id:
        raise SiteChangeError("site.site_id", f"changed from {current.site_id!r} to "
                              f"{new.site_id!r} mid-stream: refused (restart for another site)")


def max_block_samples(rate_hz: float) -> int:
    """The most samples per channel a node accepts in one block at ``rate_hz``."""
    return max(1, round(MAX_BLOCK_S * rate_hz))

# Parameters every rclpy node has, which no node of ours declares itself.
ROS_OWN_PARAMS = frozenset({"use_sim_time", "start_type_description_service"})
# Units shown in --help from a parameter's name when the declaration gives none.
_SUFFIX_UNITS = (("_hz", "Hz"), ("_mps", "m/s"), ("_s", "s"), ("_m", "m"), ("_t", "t"),
                 ("_n", "N"))


@dataclass(frozen=True)
class Param:
    """One ROS parameter of a node: name, default (fixes the type) and what it means.

    ``default`` may be a ``Parameter.Type`` (e.g. ``DOUBLE_ARRAY``): a typed
    parameter without a value, None unless set (ROS has no typed empty array).
    ``unit`` is shown in ``--help`` (default: from the name's suffix, ``_s`` -> s);
    ``choices`` and ``minimum`` are checked at start-up.
    """

    name: str
    default: Any
    description: str
    read_only: bool = True
    unit: str = ""
    choices: tuple[Any, ...] = ()
    minimum: float | None = None

    @property
    def kind(self) -> Any:
        """The parameter's ``rclpy.parameter.Parameter.Type``."""
        from rclpy.parameter import Parameter

        return (self.default if isinstance(self.default, Parameter.Type)
                else Parameter.Type.from_parameter_value(self.default))

    @property
    def type_name(self) -> str:
        """The ROS type of the parameter (``double``, ``string[]``, ...)."""
        from rclpy.parameter import Parameter

        kind = self.kind
        return {Parameter.Type.BOOL: "bool", Parameter.Type.INTEGER: "int",
                Parameter.Type.DOUBLE: "double", Parameter.Type.STRING: "string",
                Parameter.Type.BOOL_ARRAY: "bool[]", Parameter.Type.INTEGER_ARRAY: "int[]",
                Parameter.Type.DOUBLE_ARRAY: "double[]",
                Parameter.Type.STRING_ARRAY: "string[]"}.get(kind, kind.name.lower())

    @property
    def shown_unit(self) -> str:
        if self.unit:
            return self.unit
        return next((u for suffix, u in _SUFFIX_UNITS if self.name.endswith(suffix)), "")

    @property
    def shown_default(self) -> str:
        from rclpy.parameter import Parameter

        if isinstance(self.default, Parameter.Type):
            return "(unset)"
        return repr(self.default) if isinstance(self.default, str) else str(self.default)


class ParamError(RecordError):
    """A parameter of a node that is unknown or has a bad type or value."""

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"parameter {name}", reason)


def params_help(program: str, summary: str, params: Sequence[Param]) -> str:
    """``--help`` of a node: usage and every parameter with type, default and unit."""
    rows = [(p.name, p.type_name, p.shown_default, p.shown_unit,
             p.description + (f" (one of {', '.join(map(str, p.choices))})" if p.choices
                              else "")) for p in params]
    widths = [max(len(r[i]) for r in [("name", "type", "default", "unit", ""), *rows])
              for i in range(4)]
    head = ("name", "type", "default", "unit", "meaning")
    lines = [f"usage: {program} [--help] [--ros-args [-p NAME:=VALUE ...] "
             "[--params-file FILE] [-r FROM:=TO ...]]", "", summary, "",
             "ROS parameters (-p NAME:=VALUE, or a --params-file):"]
    for r in (head, *rows):
        lines.append("  " + "  ".join(c.ljust(w) for c, w in zip(r[:4], widths, strict=True))
                     + "  " + r[4])
    return "\n".join(lines)


def _coerced(param: Param, value: Any) -> Any:
    """An integer given for a double (``-p speedup:=20``) as the double it means."""
    from rclpy.parameter import Parameter

    kind = param.kind
    if kind == Parameter.Type.DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind == Parameter.Type.DOUBLE_ARRAY and isinstance(value, (list, tuple)) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value):
        return [float(v) for v in value]
    return value


def declare_params(node: Node, params: Sequence[Param]) -> dict[str, Any]:
    """Declare ``params`` on ``node`` with descriptors; their values (overrides applied).

    Read-only by default: the nodes read their parameters once at start-up. Refused,
    with `ParamError` naming the parameter: a key of ``-p`` or the params file that no
    parameter has (with the nearest name), a value of the wrong type (an integer for
    a double is taken as that double), a value outside ``choices`` or below ``minimum``.
    """
    import difflib

    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.parameter import Parameter

    names = [p.name for p in params]
    # rclpy keeps the -p and --params-file values of this node here until declared
    overrides: dict[str, Parameter] = node._parameter_overrides
    for key in sorted(set(overrides) - set(names) - ROS_OWN_PARAMS):
        near = difflib.get_close_matches(key, names, n=1)
        raise ParamError(key, "unknown" + (f"; did you mean {near[0]}?" if near else
                                           f"; known: {', '.join(names)}"))
    values = {}
    for p in params:
        given = overrides.get(p.name)
        if given is not None:
            value = _coerced(p, given.value)
            if value is not given.value:
                overrides[p.name] = Parameter(p.name, value=value)
        try:
            values[p.name] = node.declare_parameter(
                p.name, p.default, ParameterDescriptor(description=p.description,
                                                       read_only=p.read_only)).value
        except (InvalidParameterTypeException, InvalidParameterValueException):
            raise ParamError(p.name, f"must be a {p.type_name}, got "
                                     f"{overrides[p.name].value!r}") from None
        value = values[p.name]
        if p.choices and value not in p.choices:
            raise ParamError(p.name, f"must be one of {', '.join(map(str, p.choices))}, "
                                     f"got {value!r}")
        if p.minimum is not None and value is not None and value < p.minimum:
            raise ParamError(p.name, f"must be >= {p.minimum:g}, got {value!r}")
    return values


class Health:
    """Counters of a node (messages in/out, rejections by reason) for ``/diagnostics``.

    ``count(key)`` bumps a counter; ``reject(reason, detail)`` counts one rejected
    message under ``rejected.<reason>`` and logs it, throttled per reason.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self.counters: Counter[str] = Counter()
        self.values: dict[str, str] = {}
        self.last_problem = ""

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] += n

    def reject(self, reason: str, detail: str) -> None:
        self.counters[f"rejected.{reason}"] += 1
        self.counters["rejected"] += 1
        self.last_problem = f"{reason}: {detail}"
        self._node.get_logger().warning(
            f"rejected message ({reason}): {detail}", throttle_duration_sec=LOG_THROTTLE_S
        )

    def status(self, name: str, hardware_id: str, level: str, message: str) -> HealthStatus:
        """The node's own status: every counter, every value, the last rejection."""
        values = [(k, str(v)) for k, v in sorted(self.counters.items())]
        values += sorted(self.values.items())
        if self.last_problem:
            values.append(("last_rejection", self.last_problem))
        return HealthStatus(name=name, level=level, message=message, hardware_id=hardware_id,
                            values=tuple(values))


def guard(health: Health, where: str, callback: Callable[..., Any]) -> Callable[..., None]:
    """``callback`` that never raises: an exception is logged, counted under
    ``rejected.<where>.<exception type>`` and reported by ``health`` on /diagnostics,
    and the node goes on (the node policy, in one place: `GuardedNode` applies it to
    every subscription and timer). ``SystemExit`` and ``KeyboardInterrupt`` pass: a
    node finishing by itself, or stopped."""

    def guarded(*args: Any) -> None:
        try:
            callback(*args)
        except ExternalShutdownException:
            raise
        except Exception as exc:  # any message, any bug: counted, never fatal
            health.reject(f"{where}.{type(exc).__name__}", _describe(exc))

    return guarded


def _describe(exc: BaseException) -> str:
    text = str(exc)
    return text if len(text) <= 300 else f"{text[:300]}... ({len(text)} characters)"


class GuardedNode(Node):
    """A `Node` whose every subscription and timer callback runs under `guard`, with
    its `Health` as ``self.health``: whatever a message or a bug raises in a callback,
    the node logs it, counts it, reports it on /diagnostics and goes on (a latched bad
    ``wim/site`` cannot kill it at every restart)."""

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        self.health = Health(self)  # first: Node.__init__ subscribes to /clock already
        super().__init__(node_name, **kwargs)

    def create_subscription(self, msg_type: Any, topic: str, callback: Callable[..., Any],
                            *args: Any, **kwargs: Any) -> Any:
        return super().create_subscription(
            msg_type, topic, guard(self.health, f"callback:{topic}", callback), *args, **kwargs)

    def create_timer(self, timer_period_sec: float, callback: Callable[..., Any],
                     *args: Any, **kwargs: Any) -> Any:
        name = getattr(callback, "__name__", "timer").lstrip("_")
        return super().create_timer(
            timer_period_sec, guard(self.health, f"callback:{name}", callback), *args, **kwargs)

    def create_wall_timer(self, timer_period_sec: float, callback: Callable[..., Any]) -> Any:
        """A guarded timer on the steady (wall) clock, whatever ``use_sim_time``: one that
        must fire when ``/clock`` stops (``/diagnostics``, noticing that the data stopped)."""
        from rclpy.clock import Clock, ClockType

        return self.create_timer(timer_period_sec, callback,
                                 clock=Clock(clock_type=ClockType.STEADY_TIME))


def params_file_problem(argv: Sequence[str]) -> str | None:
    """Why a ``--params-file`` of the ROS arguments cannot be used (missing, unreadable,
    not YAML), before rcl tries; None when every one is fine."""
    import yaml

    args = list(argv)
    for i, a in enumerate(args):
        if a != "--params-file":
            continue
        if i + 1 >= len(args):
            return "--params-file: needs a FILE"
        path = args[i + 1]
        try:
            with open(path, encoding="utf-8") as f:
                doc = yaml.safe_load(f)
        except OSError as exc:
            return f"--params-file {path}: {exc.strerror or exc}"
        except yaml.YAMLError as exc:
            return f"--params-file {path}: not YAML: {str(exc).splitlines()[0]}"
        if not isinstance(doc, dict):
            return f"--params-file {path}: must map node names to ros__parameters"
    return None


def run_node(make_node: Callable[[], Node], argv: Sequence[str] | None = None,
             params: Sequence[Param] = (), summary: str = "") -> int:
    """``rclpy.init``, build the node, spin; exit 0 on Ctrl-C/SIGTERM, without traceback,
    2 with one line naming the parameter for a bad one (``WimError`` while building the
    node) or for a ``--params-file`` that cannot be read.

    ``argv`` holds the program name and the ROS arguments (``--ros-args ...``); None
    means ``sys.argv``. ``-h``/``--help`` before ``--ros-args`` prints ``summary`` and
    every parameter of ``params`` (`params_help`) and exits 0 without starting.
    A node that finishes by itself (e.g. the simulator at the end of its scenario)
    calls ``rclpy.try_shutdown()``, which ends the spin, or raises ``SystemExit``
    with its exit code.
    """
    args = list(sys.argv if argv is None else argv)
    program = args[0].rsplit("/", 1)[-1] if args else "node"
    own = args[1:args.index("--ros-args")] if "--ros-args" in args else args[1:]
    if "-h" in own or "--help" in own:
        print(params_help(program, summary, params))
        return 0
    problem = params_file_problem(args)
    if problem:
        print(f"{program}: {problem}", file=sys.stderr)
        return 2
    # Our own SIGINT/SIGTERM handler raises a flag the spin loop polls: rclpy's would
    # also raise KeyboardInterrupt wherever the main thread happens to be (a node's
    # destroy, a finally), and print its traceback.
    stopped = init_with_stop_flag(args)
    node = None
    try:
        node = make_node()
        executor = rclpy.get_global_executor()
        executor.add_node(node)
        while not stopped() and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_POLL_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as done:
        return int(done.code or 0)
    except WimError as exc:  # a bad parameter: say which, exit 2
        print(f"{program}: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


SPIN_POLL_S = 0.1
"""How often a node's spin loop looks at the stop flag (s)."""


def init_with_stop_flag(args: Sequence[str]) -> Callable[[], bool]:
    """``rclpy.init(args)`` without rclpy's signal handlers; SIGINT and SIGTERM only raise
    a flag, returned as ``stopped()``, that the caller's loop polls."""
    import signal

    from rclpy.signals import SignalHandlerOptions

    flag = {"stop": False}

    def request_stop(_sig: int, _frame: object) -> None:
        flag["stop"] = True

    rclpy.init(args=list(args), signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    return lambda: flag["stop"]


def init_stoppable(program: str, argv: Sequence[str], node_name: str
                   ) -> tuple[Node, Callable[[], bool]]:
    """``rclpy.init`` without rclpy's signal handlers, and a node.

    SIGINT and SIGTERM only raise a flag, returned as ``stopped()``, that the caller's
    own loop polls: a command such as ``wim-record`` or ``wim-replay`` must finish its
    work (finalise a bag, print its report) before rclpy shuts down. The node is a
    `GuardedNode`: its callbacks never kill the command.
    """
    stopped = init_with_stop_flag([program, *argv])
    return GuardedNode(node_name), stopped


class BackgroundNode:
    """An rclpy node in a context of its own on ``domain_id``, spun by a daemon thread:
    what a benchmark or a test uses to listen to (or talk to) a graph of processes.

    ``error`` holds an exception the spin raised while the context was still up
    (a bug in a callback); ``close()`` shuts the context down and joins the thread.
    """

    def __init__(self, name: str, domain_id: int) -> None:
        import threading

        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception as exc:  # shutting down, or a bug worth seeing
                if self.context.ok():
                    self.error = exc
                return

    def close(self) -> None:
        self.context.try_shutdown()
        self._thread.join(5)
        self.node.destroy_node()
