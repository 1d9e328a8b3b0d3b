"""Who may move the robot: the operator role, or a read-only monitor.

A client is a monitor when it says so (header ``X-CSM-Role: monitor`` or
``?role=monitor`` — a self-declared downgrade, e.g. a demo screen), or when it connects
from another host without the configured operator token. The single-operator lease
comes with the safety issue; every route that moves the robot already depends on
:func:`require_operator`.
"""

from __future__ import annotations

import ipaddress
import secrets
from typing import Literal

from fastapi import HTTPException, Request, WebSocket, status

__all__ = ["Role", "client_role", "require_operator"]

Role = Literal["operator", "monitor"]


def _is_loopback(host: str | None) -> bool:
    if host in (None, "testclient", "localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def client_role(conn: Request | WebSocket) -> Role:
    if conn.headers.get("x-csm-role") == "monitor" or conn.query_params.get("role") == "monitor":
        return "monitor"
    if _is_loopback(conn.client.host if conn.client else None):
        return "operator"
    token = conn.app.state.settings.operator_token
    given = conn.headers.get("x-csm-token") or conn.query_params.get("token") or ""
    if token and secrets.compare_digest(given.encode(), token.encode()):
        return "operator"
    return "monitor"


def require_operator(request: Request) -> None:
    """Dependency of every route that moves the robot or changes what it will do."""
    if client_role(request) != "operator":
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            "monitor mode is read-only: open the console as an operator to move the robot",
        )
