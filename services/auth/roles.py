"""Roles and what each may do, as plain data and two checks (no HTTP here).

Roles are coarse on purpose: a route names the roles it admits, ``admin`` is admitted
everywhere, and a ``uav`` key additionally speaks only for the UAV it was issued for.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from services.errors import Forbidden

UAV, FLEET, ROBOT, ADMIN = "uav", "fleet", "robot", "admin"
ROLES: tuple[str, ...] = (UAV, FLEET, ROBOT, ADMIN)

ROLE_HELP = {
    UAV: "a drone: uploads its own frames and pilots, registers itself, reads round decisions",
    FLEET: "a fleet manager: rounds, allocation, exams, jobs (and uploads for any UAV)",
    ROBOT: "a robot or person asking questions: /ask, coordinate frames, memory reads",
    ADMIN: "everything, including key management",
}


@dataclass(frozen=True)
class Principal:
    """Who a request is from: the key id (never the secret), its role and, for ``uav``, its UAV."""

    key_id: str
    role: str
    name: str = ""
    uav_id: str | None = None


def admitted(roles: Iterable[str]) -> tuple[str, ...]:
    """The roles a route admits: the ones it names plus ``admin``, in canonical order."""
    wanted = set(roles) | {ADMIN}
    unknown = wanted - set(ROLES)
    if unknown:
        raise ValueError(f"unknown roles: {sorted(unknown)}")
    return tuple(r for r in ROLES if r in wanted)


def check_role(principal: Principal, roles: Iterable[str]) -> None:
    """Raise ``Forbidden`` unless the principal's role is admitted."""
    allowed = admitted(roles)
    if principal.role not in allowed:
        raise Forbidden(
            f"a {principal.role} key may not do this (allowed: {', '.join(allowed)})",
            details={"role": principal.role, "allowed": list(allowed)},
        )


def check_uav_scope(principal: Principal | None, uav_id: str) -> None:
    """A ``uav`` key may act only as its own UAV; other roles (and dev mode: None) are unscoped."""
    if principal is None or principal.role != UAV:
        return
    if principal.uav_id != uav_id:
        raise Forbidden(
            f"this uav key speaks for {principal.uav_id!r}, not {uav_id!r}",
            details={"uav_id": uav_id, "key_uav_id": principal.uav_id},
        )
