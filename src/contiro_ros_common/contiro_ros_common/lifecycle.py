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
    named ``target`` (asked again after :data:`ATTEMPT_S` without an answer)."""
    deadline = time.monotonic() + timeout_s
    while True:
        attempt_s = max(0.1, min(ATTEMPT_S, deadline - time.monotonic()))
        try:
            response = call_service(
                node, GetState, f'/{target}/get_state', GetState.Request(), attempt_s
            )
            return str(response.current_state.label)
        except TimeoutError:
            if time.monotonic() >= deadline:
                raise


#: The primary state each transition ends in when it succeeds.
GOAL_STATES = {
    'configure': 'inactive',
    'activate': 'active',
    'deactivate': 'inactive',
    'cleanup': 'unconfigured',
}
#: One attempt's wait for an answer [s]: a response can be lost while DDS still matches the
#: service's reply writer to a new client, so a silent call is checked and, if need be, resent.
ATTEMPT_S = 3.0


def change_state(node: Any, target: str, transition: str, timeout_s: float = 10.0) -> bool:
    """Ask ``target`` for ``transition`` (a name of :data:`TRANSITIONS`); True if the node made
    it (its callback returned SUCCESS). An attempt that gets no answer is followed by a
    get_state: a node already in the transition's goal state made it (the answer was lost);
    otherwise the request is sent again, until ``timeout_s`` (then ``TimeoutError``)."""
    request = ChangeState.Request()
    request.transition.id = TRANSITIONS[transition]
    deadline = time.monotonic() + timeout_s
    while True:
        attempt_s = max(0.1, min(ATTEMPT_S, deadline - time.monotonic()))
        try:
            response = call_service(
                node, ChangeState, f'/{target}/change_state', request, attempt_s
            )
            if response.success:
                return True
            # refused; or a resent request after the first one's answer was lost
            return get_state(node, target, ATTEMPT_S) == GOAL_STATES[transition]
        except TimeoutError:
            if time.monotonic() >= deadline:
                raise
        try:
            if get_state(node, target, ATTEMPT_S) == GOAL_STATES[transition]:
                return True
        except TimeoutError:
            pass
        if time.monotonic() >= deadline:
            raise TimeoutError(f'{target}: {transition} not answered within {timeout_s} s')
