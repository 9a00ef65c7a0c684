"""A client of the ROS 2 lifecycle services (``<node>/change_state``, ``<node>/get_state``):
what a lifecycle manager does, for ``contiro up`` and the tests.

Calls go out from a node that something else spins (a :class:`~contiro_ros_common.probe.
RosProbe`); each waits for its answer up to a timeout and raises ``TimeoutError`` after it.
"""

from __future__ import annotations

import time
from typing import Any

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState

#: Transition name -> lifecycle_msgs/Transition id (``shutdown`` is sent from the state the node
#: is in: see :func:`shutdown_transition`).
TRANSITIONS = {
    'configure': Transition.TRANSITION_CONFIGURE,
    'activate': Transition.TRANSITION_ACTIVATE,
    'deactivate': Transition.TRANSITION_DEACTIVATE,
    'cleanup': Transition.TRANSITION_CLEANUP,
}
_SHUTDOWN_FROM = {
    'unconfigured': Transition.TRANSITION_UNCONFIGURED_SHUTDOWN,
    'inactive': Transition.TRANSITION_INACTIVE_SHUTDOWN,
    'active': Transition.TRANSITION_ACTIVE_SHUTDOWN,
}


def shutdown_transition(state: str) -> int:
    """The shutdown transition's id from primary state ``state`` (its label)."""
    if state not in _SHUTDOWN_FROM:
        raise ValueError(f'no shutdown transition from state {state!r}')
    return int(_SHUTDOWN_FROM[state])


def _call(node: Any, service_type: Any, name: str, request: Any, timeout_s: float) -> Any:
    client = node.create_client(service_type, name)
    try:
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise TimeoutError(f'no service {name}')
        future = client.call_async(request)
        deadline = time.monotonic() + timeout_s
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.005)
        if not future.done():
            raise TimeoutError(f'{name} did not answer within {timeout_s} s')
        return future.result()
    finally:
        node.destroy_client(client)


def get_state(node: Any, target: str, timeout_s: float = 10.0) -> str:
    """The primary state (``unconfigured``, ``inactive``, ``active``, ``finalized``) of the node
    named ``target``."""
    response = _call(node, GetState, f'/{target}/get_state', GetState.Request(), timeout_s)
    return str(response.current_state.label)


def change_state(node: Any, target: str, transition: str | int, timeout_s: float = 10.0) -> bool:
    """Ask ``target`` for ``transition`` (a name of :data:`TRANSITIONS` or an id); True if the
    node made it (its callback returned SUCCESS)."""
    transition_id = TRANSITIONS[transition] if isinstance(transition, str) else int(transition)
    request = ChangeState.Request()
    request.transition.id = transition_id
    response = _call(node, ChangeState, f'/{target}/change_state', request, timeout_s)
    return bool(response.success)
