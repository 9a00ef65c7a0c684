"""A client of the ROS 2 lifecycle services (``<node>/change_state``, ``<node>/get_state``):
what a lifecycle manager does, for ``contiro up`` and the tests.

Calls go out from a node that something else spins (a :class:`~contiro_ros_common.probe.
RosProbe`); each waits for its answer up to a timeout and raises ``TimeoutError`` after it.
"""

from __future__ import annotations

from typing import Any

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState

from contiro_ros_common.services import call_service

#: Transition name -> lifecycle_msgs/Transition id (the shutdown transitions are not needed:
#: stopping a node's process runs its safe stop).
TRANSITIONS = {
    'configure': Transition.TRANSITION_CONFIGURE,
    'activate': Transition.TRANSITION_ACTIVATE,
    'deactivate': Transition.TRANSITION_DEACTIVATE,
    'cleanup': Transition.TRANSITION_CLEANUP,
}


def get_state(node: Any, target: str, timeout_s: float = 10.0) -> str:
    """The primary state (``unconfigured``, ``inactive``, ``active``, ``finalized``) of the node
    named ``target``."""
    response = call_service(node, GetState, f'/{target}/get_state', GetState.Request(), timeout_s)
    return str(response.current_state.label)


def change_state(node: Any, target: str, transition: str | int, timeout_s: float = 10.0) -> bool:
    """Ask ``target`` for ``transition`` (a name of :data:`TRANSITIONS` or an id); True if the
    node made it (its callback returned SUCCESS)."""
    transition_id = TRANSITIONS[transition] if isinstance(transition, str) else int(transition)
    request = ChangeState.Request()
    request.transition.id = transition_id
    response = call_service(node, ChangeState, f'/{target}/change_state', request, timeout_s)
    return bool(response.success)
