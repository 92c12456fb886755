"""What fix_node and ekf_node share as drop-in localization nodes: the lifecycle, the
``~/enable`` and ``~/reset`` services, run-time parameters and QoS.

Lifecycle (opt-in, as robot_localization does it)
-------------------------------------------------
Both nodes are ``rclpy.lifecycle`` nodes.  With ``managed: false`` (the default) the
constructor configures and activates them itself, so they start as plain nodes did and a bad
parameter or map raises from the constructor (``main`` exits with status 2).  With
``managed: true`` they wait, unconfigured, for a lifecycle manager (``~/change_state``):

=============  ==============================================================
configure      parameters checked (the table's messages), map loaded, publishers and the
               diagnostics timer made; a failure logs the error and stays unconfigured
activate       subscriptions made: messages flow, fixes are matched / fused
deactivate     subscriptions destroyed (publishers stay; only diagnostics are sent)
cleanup        everything destroyed, back to unconfigured
shutdown       cleanup from any state
=============  ==============================================================

Services
--------
``~/enable`` (std_srvs/SetBool) sets the ``enabled`` parameter (matching / fusing on or off;
diagnostics report it) and ``~/reset`` (std_srvs/Trigger) clears the node's buffers and
returns its filter to the initial state.  Both answer ``success: false`` with the reason
unless the node is active.

Run-time parameters
-------------------
The table's ``runtime`` entries may be set while the node runs: the new set of values is
validated by the table as at start-up, refused with the same message (the old value kept)
or applied at once.  Every other parameter is declared read-only, and a set names it so.

QoS
---
Every publisher and subscription is made with ``QoSOverridingOptions`` (history, depth,
reliability, durability), so ``qos_overrides./<topic>.<publisher|subscription>.<policy>``
parameters are honoured.  :func:`latched_qos` is the profile of the last fix and the filter's
health: reliable, transient-local, depth 1 (a late subscriber gets the last one).
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from std_srvs.srv import SetBool, Trigger

from ..errors import BathyFixError, ConfigError
from ..interfaces.params.table import ParamTable
from .parameters import declare_table, read_table

__all__ = ["ACTIVE", "INACTIVE", "UNCONFIGURED", "ManagedNode", "latched_qos", "qos_options"]

UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = "unconfigured", "inactive", "active", "finalized"


def latched_qos() -> QoSProfile:
    """Reliable, transient-local, keep last 1: the latest message waits for late joiners."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def qos_options() -> QoSOverridingOptions:
    """Override options of every publisher and subscription (module docstring)."""
    return QoSOverridingOptions.with_default_policies()


class ManagedNode(LifecycleNode):
    """Base of fix_node and ekf_node (module docstring).

    Subclasses call :meth:`start` at the end of their constructor and implement
    ``_configure()`` (raises ConfigError / MapError), ``_activate()``, ``_deactivate()``,
    ``_cleanup()``, ``_apply(params)`` (a validated run-time change, the node configured)
    and ``_reset() -> str``.

    Attributes
    ----------
    params : the validated value object, frames prefixed (``frame_prefix``); None until the
        node is configured
    lifecycle_state : 'unconfigured', 'inactive', 'active' or 'finalized'
    """

    #: exceptions of configure that are the user's to fix (the subclass may add MapError)
    user_errors: tuple[type[BaseException], ...] = (ConfigError,)

    def __init__(self, node_name: str, table: ParamTable, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._table = table
        self.params: Any = None
        self.lifecycle_state = UNCONFIGURED
        self._configure_error: BaseException | None = None
        declare_table(self, table, validate=False)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_service(SetBool, "~/enable", self._srv_enable)
        self.create_service(Trigger, "~/reset", self._srv_reset)

    @property
    def managed(self) -> bool:
        """Whether the node waits for a lifecycle manager (the ``managed`` parameter)."""
        return self.get_parameter("managed").value is True

    def start(self) -> None:
        """Unmanaged: configure and activate now, raising the configure error (a bad
        parameter or map); managed: wait for the lifecycle manager."""
        if self.managed:
            self.get_logger().info(f"{self.get_name()}: managed, waiting to be configured")
            return
        self.trigger_configure()
        if self._configure_error is not None:
            raise self._configure_error
        if self.lifecycle_state != INACTIVE:  # a bug in configure: rclpy logged it
            raise RuntimeError(f"{self.get_name()}: configure failed ({self.lifecycle_state})")
        self.trigger_activate()

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._configure_error = None
        try:
            self.params = read_table(self, self._table).with_frame_prefix()
            self._configure()
        except self.user_errors as exc:
            self._configure_error = exc
            self.get_logger().error(f"configure failed: {exc}")
            self._safe_cleanup()
            self.params = None
            return TransitionCallbackReturn.FAILURE
        self.lifecycle_state = INACTIVE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._activate()
        self.lifecycle_state = ACTIVE
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate()
        self.lifecycle_state = INACTIVE
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._safe_cleanup()
        self.params = None
        self.lifecycle_state = UNCONFIGURED
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.lifecycle_state == ACTIVE:
            self._deactivate()
        self._safe_cleanup()
        self.lifecycle_state = FINALIZED
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._safe_cleanup()
        self.lifecycle_state = UNCONFIGURED
        return TransitionCallbackReturn.SUCCESS

    def _safe_cleanup(self) -> None:
        try:
            self._cleanup()
        except Exception as exc:  # noqa: BLE001 - a failed cleanup must not stop the node
            self.get_logger().error(f"cleanup failed: {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, changed: list[Parameter]) -> SetParametersResult:
        """Validate a run-time change as at start-up; apply it when configured."""
        t = self._table
        ours = {p.name: p.value for p in changed if p.name in t.by_name}
        if not ours:  # ROS's own (use_sim_time, qos_overrides.*) or unknown: rclpy decides
            return SetParametersResult(successful=True)
        fixed = [n for n in ours if not t.by_name[n].runtime]
        if fixed:
            return SetParametersResult(successful=False, reason=(
                f"{t.node_name} parameter {fixed[0]!r} is read-only: it is read once at "
                f"start-up (restart the node to change it); the run-time parameters are "
                f"{', '.join(t.runtime_names)}"))
        values = {n: self.get_parameter(n).value for n in t.names}
        values.update(ours)
        try:
            new = t.validate(values, source=f"node {self.get_fully_qualified_name()}")
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if self.params is not None:
            new = new.with_frame_prefix()
            self._apply(new)
            self.params = new
            self.get_logger().info("parameters set: " + ", ".join(
                f"{n}={v!r}" for n, v in ours.items()))
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ services
    def refusal(self, service: str, needs: tuple[str, ...] = (ACTIVE,)) -> str | None:
        """Why ``service`` cannot run in the current lifecycle state, or None."""
        if self.lifecycle_state in needs:
            return None
        return (f"{self.get_name()} is {self.lifecycle_state}: ~/{service} needs it "
                f"{' or '.join(needs)}")

    def _srv_enable(self, request: SetBool.Request, response: SetBool.Response):
        why = self.refusal("enable")
        if why is not None:
            response.success, response.message = False, why
            return response
        result = self.set_parameters([Parameter("enabled", value=bool(request.data))])[0]
        response.success = result.successful
        response.message = (("enabled" if request.data else "disabled") if result.successful
                            else result.reason)
        return response

    def _srv_reset(self, request: Trigger.Request, response: Trigger.Response):
        why = self.refusal("reset")
        if why is not None:
            response.success, response.message = False, why
            return response
        try:
            response.message = self._reset()
            response.success = True
        except (BathyFixError, ValueError) as exc:
            response.success, response.message = False, f"reset failed: {exc}"
        return response

    def destroy_node(self) -> None:
        """Clean up (worker threads, timers) and destroy the node."""
        if self.lifecycle_state in (ACTIVE, INACTIVE):
            if self.lifecycle_state == ACTIVE:
                self._deactivate()
            self._safe_cleanup()
            self.lifecycle_state = FINALIZED
        super().destroy_node()

    # ------------------------------------------------------------------ subclass hooks
    def _configure(self) -> None:
        raise NotImplementedError

    def _activate(self) -> None:
        raise NotImplementedError

    def _deactivate(self) -> None:
        raise NotImplementedError

    def _cleanup(self) -> None:
        raise NotImplementedError

    def _apply(self, params: Any) -> None:
        raise NotImplementedError

    def _reset(self) -> str:
        raise NotImplementedError
