"""One blocking service call from a node that another thread spins (probes, the launcher)."""

from __future__ import annotations

import time
from typing import Any


def call_service(node: Any, service_type: Any, name: str, request: Any, timeout_s: float) -> Any:
    """Call ``name`` and wait for the response; ``TimeoutError`` if the service is not offered
    or does not answer within ``timeout_s`` (each)."""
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
