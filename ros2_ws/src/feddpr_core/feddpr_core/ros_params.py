"""Declare the typed config (``feddpr_core.config``) as ROS parameters of a node.

Every node of the graph takes the same dotted keys as the YAML (``env.k_max``,
``fl.seed``, ...), so one file serves the in-process trainer and ``--params-file``:

    /feddpr/uav_mec_sim:
      ros__parameters:
        config_file: ""            # optional base YAML in feddpr's own format
        env: {k_max: 12}

Precedence: packaged defaults <- ``config_file`` <- individual ROS parameters. Invalid values
raise ``ConfigError`` naming the parameter before the node creates anything else.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterValueException

from .config import (ConfigError, ExperimentConfig, key_constraints, key_descriptions,
                     load_config, to_flat_dict)


def _ros_value(value):
    return list(value) if isinstance(value, tuple) else value


def declare_experiment_parameters(node, sections: Iterable[str]) -> ExperimentConfig:
    """Declare ``config_file`` and every key of ``sections``; return the validated config.

    Each is read-only (the world and the trainers are built from them: a change mid-run could
    not take effect), each described by its comment in paper.yaml.
    """
    config_file = node.declare_parameter(
        "config_file", "",
        ParameterDescriptor(description="feddpr YAML to load before the individual parameters "
                                        "('' = the paper's Table 2)", read_only=True)).value
    base = load_config(config_file or None)
    wanted = tuple(sections)
    described, constrained = key_descriptions(), key_constraints()
    overrides = {}
    for key, default in to_flat_dict(base).items():
        if key.split(".")[0] not in wanted:
            continue
        rule, bounds = constrained.get(key, ("", None))
        descriptor = ParameterDescriptor(
            description=described.get(key) or "feddpr configuration key (paper.yaml)",
            additional_constraints=(f"{rule}; " if rule else "")
            + "validated at start-up; read-only while running",
            read_only=True)
        value = _declare_in_range(node, key, _ros_value(default), descriptor, bounds)
        if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
            value = list(value)
        if value != _ros_value(default):
            overrides[key] = value
    try:
        return load_config(config_file or None, overrides)
    except ConfigError as exc:
        raise ConfigError(f"{node.get_fully_qualified_name()}: {exc}") from exc


class NodeParameters:
    """A node's own parameters (beside the config keys).

    Each is declared with its description and constraint, checked at start-up (a refused value
    raises ConfigError, so the node exits 2 with the reason), and, for the ``live`` ones,
    checked again and applied on ``ros2 param set``; a refused set answers with the reason.
    The others are read-only.

        params = NodeParameters(node)
        rate = params.declare("rate_hz", 1.0, "steps per second in realtime mode",
                              positive, live=True, apply=node.set_rate)
    """

    def __init__(self, node):
        self.node = node
        self._checks: dict[str, Callable[[Any], str | None]] = {}
        self._apply: dict[str, Callable[[Any], None]] = {}
        node.add_on_set_parameters_callback(self._on_set)

    def declare(self, name: str, default, description: str,
                check: Callable[[Any], str | None] | None = None, *, live: bool = False,
                apply: Callable[[Any], None] | None = None, constraint: str = ""):
        """Return the parameter's value (after --params-file / -p).

        ``check(value)`` returns why a value is refused (None: fine) and ``constraint`` says it
        in words for ``ros2 param describe``; ``apply(value)`` takes a live change.
        """
        descriptor = ParameterDescriptor(description=description, read_only=not live,
                                         additional_constraints=constraint)
        value = _declare_in_range(self.node, name, default, descriptor,
                                  getattr(check, "bounds", None))
        if check is not None:
            reason = check(value)
            if reason:
                raise ConfigError(f"invalid parameter '{name}': {reason}")
            self._checks[name] = check
        if live and apply is not None:
            self._apply[name] = apply
        return value

    def _on_set(self, parameters):
        from rcl_interfaces.msg import SetParametersResult

        for parameter in parameters:
            check = self._checks.get(parameter.name)
            reason = check(parameter.value) if check is not None else None
            if reason:
                return SetParametersResult(successful=False,
                                           reason=f"{parameter.name}: {reason}")
        for parameter in parameters:
            apply = self._apply.get(parameter.name)
            if apply is not None:
                apply(parameter.value)
                self.node.get_logger().info(f"{parameter.name} set to {parameter.value!r}")
        return SetParametersResult(successful=True)


def _declare_in_range(node, name: str, default, descriptor, bounds):
    """Declare a parameter with its bounds as the descriptor's range; return its value.

    A value given outside the range is declared without it, so that the caller's own check
    refuses it with its reason (rclpy's refusal would be a bare exception).
    """
    _add_range(descriptor, default, bounds)
    try:
        return node.declare_parameter(name, default, descriptor).value
    except InvalidParameterValueException:
        descriptor.integer_range, descriptor.floating_point_range = [], []
        return node.declare_parameter(name, default, descriptor).value


def _add_range(descriptor, default, bounds) -> None:
    """Show a check's inclusive bounds as the descriptor's range (ros2 param describe)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange

    if bounds is None or isinstance(default, bool):
        return
    low, high = bounds
    if isinstance(default, int):
        descriptor.integer_range = [IntegerRange(
            from_value=int(low), to_value=int(high) if math.isfinite(high) else 2 ** 63 - 1,
            step=1)]
    elif isinstance(default, float):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(low), to_value=float(high), step=0.0)]


def at_least(low: float, unit: str = "", strict: bool = False) -> Callable[[Any], str | None]:
    """Return a check: the value is a number >= low (> low when strict)."""
    def check(value):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and \
            math.isfinite(value) and (value > low if strict else value >= low)
        return None if ok else f"must be {'>' if strict else '>='} {low}{unit}, got {value!r}"
    if not strict:                 # a range is inclusive: a strict bound stays in words
        check.bounds = (low, math.inf)
    return check


def within(low: float, high: float, unit: str = "") -> Callable[[Any], str | None]:
    """Return a check: low <= value <= high."""
    def check(value):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and \
            low <= value <= high
        return None if ok else f"must be in [{low}, {high}]{unit}, got {value!r}"
    check.bounds = (low, high)
    return check


def one_of(choices) -> Callable[[Any], str | None]:
    return lambda value: None if value in choices else \
        f"{value!r} is not one of {list(choices)}"


def without_qos_events() -> dict:
    """Keyword arguments that create a publisher/subscription without QoS-event handlers.

    rclpy rebuilds its wait set from every entity on each spin; with the default
    incompatible-QoS handlers on the sim node's ~50 per-UAV endpoints that rebuild cost more
    than a lockstep step itself (profiled). Used on the per-UAV endpoints only; the fleet-wide
    topics keep rclpy's default warnings.
    """
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks

    return {"publisher": {"event_callbacks": PublisherEventCallbacks(use_default_callbacks=False)},
            "subscription": {"event_callbacks":
                             SubscriptionEventCallbacks(use_default_callbacks=False)}}


def float_array(values, typecode: str = "f"):
    """Return a numpy array as the ``array.array`` a ROS float32[]/float64[] field holds.

    It is copied in one block (assigning the ndarray itself converts element by element).
    """
    import array

    import numpy as np

    dtype = np.float32 if typecode == "f" else np.float64
    return array.array(typecode, np.ascontiguousarray(values, dtype=dtype).tobytes())


def log_at(logger, level: str, text: str) -> None:
    """Log ``text`` at ``level`` ("info", "warning" or "error") for a ROS-free core.

    One call site per severity: rclpy remembers each call site's severity and raises
    "Logger severity cannot be changed between calls" when one site logs at two.
    """
    if level == "info":
        logger.info(text)
    elif level == "warning":
        logger.warning(text)
    elif level == "error":
        logger.error(text)
    else:
        raise ValueError(f"log level must be info, warning or error, got {level!r}")


def require(condition: bool, name: str, message: str) -> None:
    """Fail fast on a node-specific parameter."""
    if not condition:
        raise ConfigError(f"invalid parameter '{name}': {message}")


def declare_lockstep_spin(params: NodeParameters) -> float:
    """Return the ``lockstep_spin_s`` parameter of a lockstep node (the sim, an agent).

    It is how long its SubscriptionWaiter polls before it blocks; 0 (the default) blocks at
    once.
    """
    return float(params.declare(
        "lockstep_spin_s", 0.0, "s a lockstep wait polls before it blocks (0 = block at once)",
        within(0.0, 0.01, " s"), constraint="0 <= value <= 0.01 s"))


def declare_run_id(params: NodeParameters, server: bool = False) -> str:
    """Return the ``run_id`` parameter: the run a node follows (run_identity.py)."""
    from .run_identity import run_id_problem

    what = ("this run's id ('' = a new one, or the run's own on resume)" if server else
            "the run this node follows ('' = the first server heard)")
    return params.declare("run_id", "", what + "; 16 hex digits, as in <run>/run_id",
                          run_id_problem, constraint="'' or 16 hex digits")


def end_run(node, message: str, code: int = 0) -> None:
    """Say why and end the process's spin with exit ``code`` (0: the node's work is done)."""
    log_at(node.get_logger(), "info" if code == 0 else "error", message)
    future = getattr(node, "run_complete", None)
    if future is not None and not future.done():
        future.set_result(code)


def end_run_on_write_error(node, what: str, exc: OSError) -> None:
    """End the run with exit 1 on a failed write (a full disk, a read-only directory).

    What was written before stays valid (every file is replaced atomically), so the same
    command, once the cause is gone, resumes from the last closed round.
    """
    where = f" ({exc.filename})" if exc.filename else ""
    end_run(node, f"cannot write {what}{where}: {exc.strerror or exc}. Free space (or fix the "
                  "permissions) and start the run again: it resumes from its last closed "
                  "round", code=1)


def _spin_quietly(executor) -> None:
    """Spin a background executor until it or the context is shut down."""
    from rclpy.executors import ExternalShutdownException

    try:
        executor.spin()
    except (ExternalShutdownException, KeyboardInterrupt):
        pass
    except Exception:
        import traceback

        import rclpy

        if rclpy.ok():   # a bug, not the context going away under it: say so
            traceback.print_exc()


def spin_nodes(nodes) -> int:
    """Spin the nodes on one executor until the run ends, then destroy them.

    The run ends when one of them ends it (``end_run``), or on Ctrl-C, SIGTERM or a shutdown.
    Return the exit code of main(): 0, or 1 after printing the traceback of a callback that
    raised while the process was still running (one raised because a signal shut the context
    down under it is part of stopping).
    """
    import gc
    import signal
    import sys
    import threading
    import traceback

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.task import Future

    # rclpy's EventsExecutor halves lockstep latency in isolation, but with it our server and
    # agent nodes never showed up in the graph here, so the default executor it is.
    executor = SingleThreadedExecutor()
    # Nodes that only answer services nobody waits for in lockstep (``spin_in_background``:
    # the agents' parameter services) spin on a thread of their own, off the lockstep path.
    background = SingleThreadedExecutor()
    run_complete = Future()
    _STOP.future = run_complete       # SIGINT / SIGTERM from now on end the spin (exit 0)
    for node in nodes:
        node.run_complete = run_complete
        (background if getattr(node, "spin_in_background", False) else executor).add_node(node)
    thread = None
    if background.get_nodes():
        thread = threading.Thread(target=_spin_quietly, args=(background,), daemon=True,
                                  name="parameter-services")
        thread.start()
    # Everything built so far (modules, torch, the nodes) lives for the whole run: keep it out
    # of the garbage collector's full passes, which otherwise stall a lockstep step now and then.
    gc.freeze()
    code = 0
    try:
        while not run_complete.done():
            # in slices, so that a signal's Python handler runs (rclpy's own is off: run_node)
            executor.spin_until_future_complete(run_complete, timeout_sec=SIGNAL_CHECK_S)
        if run_complete.done() and isinstance(run_complete.result(), int):
            code = run_complete.result()      # end_run's code: 2 for a refused configuration
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BaseException:
        if rclpy.ok():   # a bug in a callback: report it and end the process cleanly
            print(traceback.format_exc(), file=sys.stderr)
            code = 1
    finally:
        # A second Ctrl-C (a terminal and ros2 launch both send one) must not cut the
        # clean-up short.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        executor.shutdown()
        background.shutdown()
        if thread is not None:
            thread.join(timeout=5.0)
        for node in nodes:
            try:
                node.destroy_node()
            except Exception:   # its context is already gone
                pass
        rclpy.try_shutdown()
    return code


# Seconds the main executor spins before looking for a stop signal again.
SIGNAL_CHECK_S = 0.1


class _StopOnSignal:
    """SIGINT and SIGTERM end a node process cleanly, with exit code 0.

    While the nodes are being built, a signal raises KeyboardInterrupt (run_node returns
    0); once they spin, it completes the spin's future, and spin_nodes tears down.
    """

    def __init__(self):
        self.future = None

    def install(self) -> None:
        import signal

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self.on_signal)

    def on_signal(self, signum, frame) -> None:
        if self.future is None:
            raise KeyboardInterrupt
        if not self.future.done():
            self.future.set_result(0)


_STOP = _StopOnSignal()


def _die_with_launcher() -> None:
    """Ask Linux for SIGTERM when the launcher that started this process dies.

    Only where scripts/feddpr_graph.py said so (FEDDPR_DIE_WITH_PARENT = its pid): a node
    started by hand or by ros2 launch keeps the usual life of a process.
    """
    import ctypes
    import os
    import signal
    import sys

    launcher = os.environ.get("FEDDPR_DIE_WITH_PARENT")
    if not launcher or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)    # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(launcher):               # it died before we asked
        os.kill(os.getpid(), signal.SIGTERM)


def run_node(make_nodes, label: str, args=None, errors=(ConfigError,)) -> int:
    """Act as main() of a feddpr node: init, build, spin until the run ends, Ctrl-C or SIGTERM.

    A refused configuration exits 2 with its message. ``make_nodes()`` returns a node or a
    list of nodes (one executor, one thread: spin_nodes).
    """
    import sys

    import rclpy

    from rclpy.signals import SignalHandlerOptions

    from .executables import signalled_early

    _die_with_launcher()
    # Our handlers, not rclpy's: rclpy's shuts the context down inside the signal, and the
    # nodes are then destroyed after their rmw is gone. With a ros2 daemon on the domain that
    # crashed the sim in Fast DDS's DataWriter deletion 2 times in 60 SIGINTs (measured, 0 in
    # 60 with ours). Ours end the spin; the nodes go, then the context, in that order.
    _STOP.install()
    if signalled_early():   # held by the entry point (executables.py) while importing
        return 0
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        nodes = make_nodes()
    except errors as exc:
        print(f"[{label}] {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        return 0
    return spin_nodes(nodes if isinstance(nodes, list) else [nodes])
