"""Keys a stack issues to itself: the demo's fleet, robot and per-UAV keys, ``laqa up``'s
service key.

A stack with auth on still has to call its own services (the orchestrator calls ingestion, GAE,
allocation and QA over HTTP). Rather than a bypass, it gets ordinary keys, created in the same
database, held only in memory and in its children's environment, and revoked when it stops.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from sqlalchemy import Engine

from services.auth import keys
from services.auth.roles import FLEET, ROBOT, UAV
from services.db.session import session_scope


@dataclass
class StackKeys:
    """Keys issued for one run (secrets in memory only; ``ids`` to revoke them)."""

    fleet: str = ""
    robot: str = ""
    uavs: dict[str, str] = field(default_factory=dict, repr=False)
    ids: list[str] = field(default_factory=list)

    def __repr__(self) -> str:  # never print a secret by accident
        return f"StackKeys(ids={self.ids})"


def issue_stack_keys(
    engine: Engine, *, label: str, uav_ids: Iterable[str] = (), robot: bool = False
) -> StackKeys:
    """A fleet key (the stack's own service calls), optionally a robot key and a uav key per id."""
    out = StackKeys()
    with session_scope(engine) as session:
        issued = keys.create_key(session, role=FLEET, name=f"{label} (service calls)")
        out.fleet = issued.key
        out.ids.append(issued.record["id"])
        if robot:
            issued = keys.create_key(session, role=ROBOT, name=f"{label} (questions)")
            out.robot = issued.key
            out.ids.append(issued.record["id"])
        for uav_id in uav_ids:
            issued = keys.create_key(session, role=UAV, uav_id=uav_id, name=f"{label} ({uav_id})")
            out.uavs[uav_id] = issued.key
            out.ids.append(issued.record["id"])
    return out


def revoke_stack_keys(engine: Engine, stack_keys: StackKeys) -> None:
    """Revoke every key of ``stack_keys`` (the run is over; nobody holds them any more)."""
    with session_scope(engine) as session:
        for key_id in stack_keys.ids:
            keys.revoke_key(session, key_id)
